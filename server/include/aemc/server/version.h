// The aemc version string, as in the top-level project() call.
#pragma once

namespace aemc::server {

/// "0.1.0" style version of this build.
const char* Version() noexcept;

}  // namespace aemc::server
