// Bounded-size Eigen types and status codes shared by the control library.
#pragma once

#include <Eigen/Core>
#include <complex>
#include <cstdint>

namespace aemc::control {

/// Largest state dimension, including the dynamic ESO's extra state p.
inline constexpr int kMaxStates = 8;
/// Largest number of command channels.
inline constexpr int kMaxInputs = 3;
/// Largest number of measured outputs across all sensor channels.
inline constexpr int kMaxOutputs = 4;

// Runtime sizes with compile-time bounds: dimensions come from the model, storage lives
// inline, so nothing on the per-measurement path touches the heap.
using MatX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxStates,
                           kMaxStates>;
using VecX = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxStates, 1>;
using RowVecX = Eigen::Matrix<double, 1, Eigen::Dynamic, Eigen::RowMajor, 1, kMaxStates>;
using MatXU = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxStates,
                            kMaxInputs>;
using MatUX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxInputs,
                            kMaxStates>;
using MatYX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxOutputs,
                            kMaxStates>;
using MatXY = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxStates,
                            kMaxOutputs>;
using MatUU =
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxInputs, kMaxInputs>;
using VecU = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxInputs, 1>;
using VecY = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxOutputs, 1>;
using CVecX = Eigen::Matrix<std::complex<double>, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxStates, 1>;

/// Outcome of a per-message operation. Anything but kOk leaves all state untouched.
enum class Status : std::uint8_t {
  kOk = 0,
  kNonFinite,          ///< NaN or Inf in a measurement or command
  kWrongSize,          ///< vector size does not match the channel or model
  kUnknownChannel,     ///< sensor channel not declared
  kStampNotIncreasing, ///< T_i <= minimum interval (stamp backwards or repeated)
  kIntervalTooLong,    ///< T_i beyond the configured maximum
  kTooOld,             ///< older than everything in the replay buffer
  kDuplicate,          ///< same stamp and channel already processed
  kNotInitialized,     ///< no measurement accepted yet
  kNoGains,            ///< placement failed for this interval and none ever succeeded
};

/// Stable snake_case name of a status, used for counters and logs.
const char* to_string(Status s);

}  // namespace aemc::control
