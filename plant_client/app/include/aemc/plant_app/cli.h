// aemc-plant's command line: options, config loading, signals, exit codes.
#pragma once

#include <ostream>
#include <string>
#include <vector>

namespace aemc::plant_app {

inline constexpr int kExitOk = 0;
inline constexpr int kExitUsage = 2;   ///< bad command line (or an unwritable output file)
inline constexpr int kExitConfig = 3;  ///< bad configuration
inline constexpr int kExitNoBroker = 4;  ///< the run ended without ever connecting to the broker
inline constexpr int kExitInternal = 70;

/// Runs aemc-plant with `args` (args[0] is the program name). The summary and the live status
/// line go to `out`, usage errors to `err`, logs to stderr (spdlog). SIGINT and SIGTERM stop
/// the run (exit 0); a run that never connected to the broker exits 4.
int PlantMain(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

/// PlantMain over main()'s arguments, std::cout and std::cerr.
int RunMain(int argc, char** argv);

}  // namespace aemc::plant_app
