#pragma once
// The web client's files (client/web's bundle), loaded once at start and served from memory by
// the HTTP listener: GET / is index.html. The build puts them in a `web` directory beside the
// vwserver binary (and `cmake --install` beside the installed one); --web-root names another.

#include <filesystem>
#include <map>
#include <string>
#include <string_view>

#include "vw/geometry/types.hpp"
#include "vw/server/http.hpp"

namespace vw::server {

inline constexpr std::size_t kMaxStaticFileBytes = std::size_t{32} << 20;  // all files together

class StaticFiles {
 public:
  // Every regular file directly in `dir` whose name does not start with '.', with a content
  // type from its extension; fails (naming the file) when one cannot be read or all together
  // exceed kMaxStaticFileBytes, or when there is no index.html.
  static Result<StaticFiles> load(const std::filesystem::path& dir);
  // The file for a request path ("/" is "/index.html"), or nullptr.
  const http::StaticFile* find(std::string_view path) const;
  std::size_t size() const { return files_.size(); }

 private:
  std::map<std::string, http::StaticFile, std::less<>> files_;  // by "/name"
};

// The content type for a file name's extension (application/octet-stream when unknown).
std::string_view content_type_for(std::string_view name);

// `web` beside the running executable (/proc/self/exe), or empty when there is none.
std::filesystem::path default_web_root();

}  // namespace vw::server
