// vwsim: offline command-line access to the geometry core.
#include <iostream>
#include <string>

#include <CLI/CLI.hpp>

#include "vwsim_commands.hpp"

int main(int argc, char** argv) {
  CLI::App app{"vwsim: the virtual world's geometry and simulation, offline"};
  app.require_subcommand(1);
  int status = 0;
  vwsim::add_rotation_command(app, status);
  vwsim::add_mesh_commands(app, status);
  vwsim::add_world_commands(app, status);
  std::string names;
  bool known = false;
  for (const CLI::App* sub : app.get_subcommands({})) {
    names += " " + sub->get_name();
    known |= argc > 1 && sub->get_name() == argv[1];
  }
  if (argc > 1 && argv[1][0] != '-' && !known) {
    std::cerr << "vwsim: unknown command '" << argv[1] << "' (commands:" << names << ")\n";
    return 2;
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  return status;
}
