#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include "vw/meshio/mesh_io.hpp"

namespace vw {

namespace {

bool is_space(char c) {
  return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f';
}

// Splits a line into whitespace-separated tokens.
void tokenize(std::string_view line, std::vector<std::string_view>& out) {
  out.clear();
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_space(line[i])) ++i;
    std::size_t j = i;
    while (j < line.size() && !is_space(line[j])) ++j;
    if (j > i) out.push_back(line.substr(i, j - i));
    i = j;
  }
}

bool parse_float(std::string_view s, float& out) {
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  double v = 0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || end != s.data() + s.size() || s.empty()) return false;
  if (!std::isfinite(v) || std::fabs(v) > std::numeric_limits<float>::max()) return false;
  out = static_cast<float>(v);
  return true;
}

bool parse_int(std::string_view s, long long& out) {
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
  return ec == std::errc() && end == s.data() + s.size() && !s.empty();
}

}  // namespace

Result<Mesh> load_obj(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return fail("cannot open '" + path + "': " + std::strerror(errno));
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) return fail("cannot read '" + path + "': " + std::strerror(errno));
  const std::string text = buffer.str();

  Mesh mesh;
  std::size_t line_no = 0;
  auto error = [&](const std::string& what) {
    return fail(path + ":" + std::to_string(line_no) + ": " + what);
  };
  // Positive indices may point at vertices defined later; they are checked at the end.
  struct Deferred {
    std::size_t line;
    long long index;
  };
  std::vector<Deferred> deferred;
  std::vector<std::string_view> tokens;
  std::vector<std::uint32_t> corners;

  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string_view line(text.data() + pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (const auto hash = line.find('#'); hash != std::string_view::npos)
      line = line.substr(0, hash);
    tokenize(line, tokens);
    if (tokens.empty()) continue;

    if (tokens[0] == "v") {
      if (tokens.size() < 4) {
        return error("vertex needs 3 coordinates, got " + std::to_string(tokens.size() - 1));
      }
      float xyz[3];
      for (std::size_t i = 1; i < tokens.size(); ++i) {
        float value = 0;
        if (!parse_float(tokens[i], value)) {
          return error("bad number '" + std::string(tokens[i]) + "' in vertex");
        }
        if (i <= 3) xyz[i - 1] = value;  // the rest (w, or r g b colours) is ignored
      }
      if (mesh.vertices.size() >= std::numeric_limits<std::uint32_t>::max() - 1) {
        return error("too many vertices");
      }
      mesh.vertices.emplace_back(xyz[0], xyz[1], xyz[2]);
    } else if (tokens[0] == "f") {
      if (tokens.size() < 4) {
        return error("face needs at least 3 vertices, got " + std::to_string(tokens.size() - 1));
      }
      corners.clear();
      for (std::size_t i = 1; i < tokens.size(); ++i) {
        // v, v/vt, v//vn, v/vt/vn: only the position index is used; the others must be integers.
        std::string_view corner = tokens[i];
        std::string_view parts[3];
        std::size_t count = 0;
        while (true) {
          const std::size_t slash = corner.find('/');
          if (count == 3)
            return error("face corner '" + std::string(tokens[i]) + "' has more than 3 parts");
          parts[count++] = corner.substr(0, slash);
          if (slash == std::string_view::npos) break;
          corner.remove_prefix(slash + 1);
        }
        long long index = 0;
        if (!parse_int(parts[0], index)) {
          return error("bad vertex index '" + std::string(parts[0]) + "' in face corner '" +
                       std::string(tokens[i]) + "'");
        }
        for (std::size_t k = 1; k < count; ++k) {
          long long other = 0;
          if ((k == 1 && parts[k].empty() && count == 3) ||
              (parse_int(parts[k], other) && other != 0)) {
            continue;
          }
          return error("bad " + std::string(k == 1 ? "texture" : "normal") + " index '" +
                       std::string(parts[k]) + "' in face corner '" + std::string(tokens[i]) + "'");
        }
        const auto defined = static_cast<long long>(mesh.vertices.size());
        long long resolved = 0;
        if (index == 0) {
          return error("vertex index 0 is out of range (OBJ indices start at 1)");
        } else if (index < 0) {
          resolved = defined + index;
          if (resolved < 0) {
            return error("relative vertex index " + std::to_string(index) +
                         " is out of range (only " + std::to_string(defined) +
                         " vertices defined so far)");
          }
        } else {
          resolved = index - 1;
          if (resolved >= std::numeric_limits<std::uint32_t>::max()) {
            return error("vertex index " + std::to_string(index) + " is out of range");
          }
          if (resolved >= defined) deferred.push_back({line_no, index});
        }
        corners.push_back(static_cast<std::uint32_t>(resolved));
      }
      for (std::size_t i = 1; i + 1 < corners.size(); ++i) {
        mesh.triangles.push_back({corners[0], corners[i], corners[i + 1]});
      }
    }
    // vt, vn, o, g, usemtl, mtllib, s, l, p and unknown statements carry nothing we use.
  }

  for (const Deferred& d : deferred) {
    if (d.index > static_cast<long long>(mesh.vertices.size())) {
      return fail(path + ":" + std::to_string(d.line) + ": vertex index " +
                  std::to_string(d.index) + " is out of range (the file has " +
                  std::to_string(mesh.vertices.size()) + " vertices)");
    }
  }
  if (mesh.triangles.empty()) {
    return fail(path + ":" + std::to_string(std::max<std::size_t>(line_no, 1)) +
                ": no faces ('f' lines) in the file");
  }
  if (auto ok = validate_mesh(mesh); !ok) return fail(path + ": " + ok.error().message);
  return mesh;
}

Result<void> save_obj(const Mesh& mesh, const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) return fail("cannot write '" + path + "': " + std::strerror(errno));
  bool ok = std::fprintf(f, "# %zu vertices, %zu triangles\n", mesh.vertices.size(),
                         mesh.triangles.size()) > 0;
  for (const Vec3& v : mesh.vertices) {
    ok = ok && std::fprintf(f, "v %.9g %.9g %.9g\n", static_cast<double>(v.x),
                            static_cast<double>(v.y), static_cast<double>(v.z)) > 0;
  }
  for (const Triangle& t : mesh.triangles) {
    ok = ok && std::fprintf(f, "f %u %u %u\n", t[0] + 1, t[1] + 1, t[2] + 1) > 0;
  }
  ok = (std::fclose(f) == 0) && ok;
  if (!ok) return fail("cannot write '" + path + "': " + std::strerror(errno));
  return {};
}

}  // namespace vw
