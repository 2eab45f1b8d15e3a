#pragma once
// Shared by vwsim and vwclient: argument lists "a,b,c" and JSON output of floats and matrices.

#include <cstddef>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "vw/geometry/types.hpp"

namespace vw::cli {

// Parses exactly `count` comma-separated finite numbers; the error names the flag and the fix.
Result<std::vector<float>> parse_list(const std::string& flag, const std::string& text,
                                      std::size_t count);

// A float as JSON: 7 significant digits, float noise (|x| < 5e-7) and -0 printed as 0.
nlohmann::ordered_json num(float x);
nlohmann::ordered_json vec(const Vec3& v);
nlohmann::ordered_json rows(const Mat3& m);
nlohmann::ordered_json rows(const Mat4& m);

// Prints a message on stderr as "vwsim: <message>" and returns the exit status to use.
int error_exit(const std::string& tool, const std::string& message);

}  // namespace vw::cli
