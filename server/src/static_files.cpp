#include "vw/server/static_files.hpp"

#include <fstream>
#include <sstream>
#include <system_error>

namespace vw::server {

std::string_view content_type_for(std::string_view name) {
  struct Type {
    std::string_view ext, type;
  };
  static constexpr Type kTypes[] = {
      {".html", "text/html; charset=utf-8"},
      {".js", "text/javascript; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},
      {".json", "application/json"},
      {".map", "application/json"},
      {".wasm", "application/wasm"},
      {".png", "image/png"},
      {".svg", "image/svg+xml"},
      {".txt", "text/plain; charset=utf-8"},
      {".ico", "image/x-icon"},
  };
  for (const Type& t : kTypes) {
    if (name.ends_with(t.ext)) return t.type;
  }
  return "application/octet-stream";
}

Result<StaticFiles> StaticFiles::load(const std::filesystem::path& dir) {
  std::error_code ec;
  std::filesystem::directory_iterator it(dir, ec);
  if (ec) {
    return fail("--web-root " + dir.string() + ": " + ec.message() +
                " (build the web client: cmake -DVW_WEB=ON, or give the bundle's directory)");
  }
  StaticFiles out;
  std::size_t total = 0;
  for (const auto& entry : it) {
    const std::string name = entry.path().filename().string();
    if (name.starts_with(".") || !entry.is_regular_file(ec)) continue;
    std::ifstream in(entry.path(), std::ios::binary);
    std::ostringstream body;
    body << in.rdbuf();
    if (!in) return fail("web client file " + entry.path().string() + ": cannot be read");
    http::StaticFile f{std::string(content_type_for(name)), std::move(body).str()};
    total += f.body.size();
    if (total > kMaxStaticFileBytes) {
      return fail("--web-root " + dir.string() + ": more than " +
                  std::to_string(kMaxStaticFileBytes >> 20) +
                  " MiB of files: give the bundle's own directory");
    }
    out.files_.emplace("/" + name, std::move(f));
  }
  if (!out.find("/")) {
    return fail("--web-root " + dir.string() + ": no index.html (the web client's page)");
  }
  return out;
}

const http::StaticFile* StaticFiles::find(std::string_view path) const {
  if (path == "/") path = "/index.html";
  auto it = files_.find(path);
  return it == files_.end() ? nullptr : &it->second;
}

std::filesystem::path default_web_root() {
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return {};
  auto dir = exe.parent_path() / "web";
  return std::filesystem::is_regular_file(dir / "index.html", ec) ? dir : std::filesystem::path{};
}

}  // namespace vw::server
