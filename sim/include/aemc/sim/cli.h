// aemc-sim's command line as a library function, so tests run it in-process.
#pragma once

#include <iosfwd>
#include <string>
#include <vector>

namespace aemc::sim {

/// Runs aemc-sim with argv-style arguments (args[0] is the program name). Output to `out`,
/// diagnostics and progress to `err`. Returns the process exit code: 0 ok, 2 bad command
/// line, 3 bad config, 1 other failure.
int SimMain(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

}  // namespace aemc::sim
