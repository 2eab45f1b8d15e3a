#pragma once
// Each vwsim subcommand registers itself on the app; its callback sets the exit status.
#include <CLI/CLI.hpp>

namespace vwsim {
void add_rotation_command(CLI::App& app, int& status);  // vwsim_rotation.cpp
void add_mesh_commands(CLI::App& app, int& status);     // vwsim_mesh.cpp: mesh-check, inside
void add_world_commands(CLI::App& app, int& status);    // vwsim_world.cpp: run, query
}  // namespace vwsim
