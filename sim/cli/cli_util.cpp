#include "cli_util.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>

namespace vw::cli {

Result<std::vector<float>> parse_list(const std::string& flag, const std::string& text,
                                      std::size_t count) {
  std::vector<float> out;
  std::size_t start = 0;
  while (start <= text.size()) {
    std::size_t end = text.find(',', start);
    if (end == std::string::npos) end = text.size();
    std::string item = text.substr(start, end - start);
    char* stop = nullptr;
    errno = 0;
    double v = std::strtod(item.c_str(), &stop);
    if (item.empty() || stop != item.c_str() + item.size() || errno == ERANGE) {
      return fail(flag + ": '" + item + "' is not a number (expected " + std::to_string(count) +
                  " comma-separated numbers, got '" + text + "')");
    }
    if (!std::isfinite(v) || std::fabs(v) > 3.0e38) {
      return fail(flag + ": '" + item + "' is not a finite number");
    }
    out.push_back(static_cast<float>(v));
    start = end + 1;
    if (end == text.size()) break;
  }
  if (out.size() != count) {
    return fail(flag + ": expected " + std::to_string(count) + " comma-separated numbers, got " +
                std::to_string(out.size()) + " in '" + text + "'");
  }
  return out;
}

nlohmann::ordered_json num(float x) {
  if (std::fabs(x) < 5e-7f) return 0.0;
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.7g", static_cast<double>(x));
  return std::strtod(buf, nullptr);
}

nlohmann::ordered_json vec(const Vec3& v) {
  return nlohmann::ordered_json::array({num(v.x), num(v.y), num(v.z)});
}

nlohmann::ordered_json rows(const Mat3& m) {
  nlohmann::ordered_json out = nlohmann::ordered_json::array();
  for (int r = 0; r < 3; ++r) out.push_back({num(at(m, r, 0)), num(at(m, r, 1)), num(at(m, r, 2))});
  return out;
}

nlohmann::ordered_json rows(const Mat4& m) {
  nlohmann::ordered_json out = nlohmann::ordered_json::array();
  for (int r = 0; r < 4; ++r) {
    out.push_back({num(at(m, r, 0)), num(at(m, r, 1)), num(at(m, r, 2)), num(at(m, r, 3))});
  }
  return out;
}

int error_exit(const std::string& tool, const std::string& message) {
  std::cerr << tool << ": " << message << "\n";
  return 2;
}

}  // namespace vw::cli
