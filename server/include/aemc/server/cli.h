// aemc-server's command line: options, start-up, signals and exit codes.
#pragma once

namespace aemc::server {

/// Exit codes of aemc-server.
enum ExitCode : int {
  kExitOk = 0,         ///< stopped by SIGINT/SIGTERM (or --help, --version)
  kExitUsage = 2,      ///< bad command line
  kExitConfig = 3,     ///< bad or unreadable configuration (file, password, TLS files)
  kExitNoBroker = 4,   ///< --require-broker and no connection at start-up
  kExitListen = 5,     ///< the metrics address (metrics.listen, --metrics) cannot be listened on
  kExitInternal = 70,  ///< unexpected failure
};

/// The whole program: parses argv, loads the config, runs the daemon until SIGINT/SIGTERM.
/// Options: --config FILE (required), --broker URI, --client-id ID, --log-level LEVEL,
/// --metrics ADDR:PORT, --require-broker, --help, --version.
int RunMain(int argc, char** argv);

}  // namespace aemc::server
