// A continuous-time linear plant x' = A x + B (u + n_a) + E d(t) (plant kind "matrices"),
// shared by aemc-sim and aemc-plant. Its sensors are plant::SensorSpec rows over x.
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "aemc/control/discretize.h"
#include "aemc/plant/disturbance.h"
#include "aemc/plant/noise.h"

namespace aemc::plant {

/// Largest state and input sizes of a "matrices" plant (the augmented state [x; d] of the
/// exact discretisation has to fit control::kMaxStates).
inline constexpr int kLinearMaxStates = 7;
inline constexpr int kLinearMaxInputs = 3;

/// Settings of LinearPlant.
struct LinearPlantConfig {
  std::vector<std::vector<double>> A;  ///< n x n, n in [1, 7]
  std::vector<std::vector<double>> B;  ///< n x nu, nu in [1, 3]
  /// Disturbance input column (n): d(t) of `disturbance` enters as E d. Empty: no disturbance.
  std::vector<double> E;
  std::vector<double> x0;  ///< initial state (n); empty: zero
  /// Process noise: white Gaussian noise of this standard deviation (input units) added to each
  /// input and held over actuator_noise_step_us (nu values; empty: none).
  std::vector<double> actuator_noise_sd;
  std::int64_t actuator_noise_step_us = 1000;
  /// Fixed integration sub-step (us) used only when the disturbance is not piecewise constant.
  std::int64_t substep_us = 1000;
  DisturbanceProfile disturbance;
  std::uint64_t seed = 1;

  int n() const { return static_cast<int>(A.size()); }
  int nu() const { return B.empty() ? 0 : static_cast<int>(B[0].size()); }

  /// @throws std::invalid_argument naming `field`.<member> and what is wrong: A square with
  /// 1 <= n <= 7, B with n rows and 1 to 3 columns, E and x0 of size n (or empty), noise sd of
  /// size nu and >= 0, finite entries, steps in [1, 3.6e9] us; a disturbance needs E.
  void validate(const std::string& field = "matrices") const;
};

/// Reads {"A", "B", "E", "x0", "actuator_noise_sd", "actuator_noise_step_us", "substep_us",
/// "disturbance", "seed"}; A and B required. Errors name "<field>.<key>" and the value.
/// @throws std::invalid_argument
LinearPlantConfig linear_plant_config_from_json(const nlohmann::json& j,
                                                const std::string& field = "matrices");

/// x' = A x + B (u + n_a(t)) + E d(t), integrated exactly (zero-order hold, Eigen's matrix
/// exponential through control::Discretize) over each piece on which u, the held actuator noise
/// and d are constant: pieces end at input changes, the noise grid, disturbance onsets and,
/// for a ramp or sinusoid, fixed sub-steps evaluated at their middle. d is carried as an extra
/// state with zero dynamics, so [x; d] has at most 8 states. Same seed and call sequence give
/// bit-identical output. Nothing throws after construction.
class LinearPlant {
 public:
  /// @throws std::invalid_argument if config.validate() does.
  explicit LinearPlant(const LinearPlantConfig& config);

  /// Integrates to t_us. Returns false (and does nothing) if t_us is before now_us().
  bool advance_to(std::int64_t t_us);
  /// Sets the input from now_us() on. Returns false and keeps the previous input if the size
  /// is not nu or a value is not finite.
  bool set_input(const std::vector<double>& u);

  int n() const { return n_; }
  int nu() const { return nu_; }
  std::int64_t now_us() const { return t_us_; }
  const std::vector<double>& state() const { return x_; }
  const std::vector<double>& input() const { return u_; }
  /// c . x (c of size n).
  double output(const std::vector<double>& c) const;
  const LinearPlantConfig& config() const { return config_; }

 private:
  const control::DiscreteModel& discrete(std::int64_t h_us);

  LinearPlantConfig config_;
  int n_;
  int nu_;
  bool with_d_;
  control::EmbeddedModel model_;  // [x; d] augmented when with_d_
  std::map<std::int64_t, control::DiscreteModel> cache_;
  std::vector<std::int64_t> breakpoints_us_;
  bool smooth_disturbance_;
  std::vector<HeldNoise> noise_;
  std::int64_t t_us_ = 0;
  std::vector<double> x_;
  std::vector<double> u_;
};

}  // namespace aemc::plant
