// aemc-server's command line: options, start-up, signals and exit codes.
#pragma once

#include <string>
#include <vector>

#include "aemc/server/config.h"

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
/// --metrics ADDR:PORT, --require-broker, --etcd URL[,URL...], --instance-id ID, --help,
/// --version.
int RunMain(int argc, char** argv);

/// --etcd and --instance-id over the file's `cluster` section: --etcd replaces the endpoints
/// (and makes a section with the defaults and instance_id = server_id if there is none);
/// --instance-id replaces the id. Empty arguments change nothing.
/// @throws std::invalid_argument for --instance-id without a section, or a value that
///         OwnershipConfig::Validate() refuses (its "cluster.<field> = <value>: <rule>").
void ApplyClusterFlags(const std::vector<std::string>& etcd, const std::string& instance_id,
                       ServerConfig* config);

}  // namespace aemc::server
