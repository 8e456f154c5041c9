// The version string comes from CMake (project VERSION).
#include "aemc/server/version.h"

#ifndef AEMC_VERSION
#error "AEMC_VERSION must be defined by the build"
#endif

namespace aemc::server {

const char* Version() noexcept { return AEMC_VERSION; }

}  // namespace aemc::server
