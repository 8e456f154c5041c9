// LinearPlant: exact (zero-order-hold) integration of a linear plant over constant pieces.
#include "aemc/plant/linear.h"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "aemc/plant/json_config.h"
#include "aemc/plant/rng.h"
#include "aemc/proto/controller_config.h"

namespace aemc::plant {

namespace {
constexpr std::int64_t kMaxStep_us = 3600LL * 1000000LL;  // one hour
constexpr std::size_t kCacheSize = 64;                    // distinct piece lengths kept

[[noreturn]] void Fail(const std::string& field, const std::string& what) {
  throw std::invalid_argument(field + ": " + what);
}

void RequireFinite(const std::string& field, const std::vector<double>& v) {
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (!std::isfinite(v[i])) Fail(field + "[" + std::to_string(i) + "]", "must be finite");
  }
}

std::vector<double> ReadVector(proto::JsonFields& f, const char* key, std::size_t n) {
  const nlohmann::json& v = f.Raw(key);
  bool ok = v.is_array() && v.size() == n;
  for (std::size_t i = 0; ok && i < n; ++i) ok = v[i].is_number();
  if (!ok) {
    f.Fail(key, "must be an array of " + std::to_string(n) + " numbers (got " + v.dump() + ")");
  }
  return v.get<std::vector<double>>();
}
}  // namespace

void LinearPlantConfig::validate(const std::string& field) const {
  const std::size_t n = A.size();
  if (n < 1 || n > static_cast<std::size_t>(kLinearMaxStates)) {
    Fail(field + ".A", "must have 1 to " + std::to_string(kLinearMaxStates) +
                           " rows, one per state (got n = " + std::to_string(n) + ")");
  }
  for (std::size_t r = 0; r < n; ++r) {
    if (A[r].size() != n) {
      Fail(field + ".A", "must be square: row " + std::to_string(r) + " has " +
                             std::to_string(A[r].size()) + " entries, n = " + std::to_string(n));
    }
    RequireFinite(field + ".A[" + std::to_string(r) + "]", A[r]);
  }
  if (B.size() != n) {
    Fail(field + ".B", "must have n = " + std::to_string(n) + " rows, one per state (got " +
                           std::to_string(B.size()) + ")");
  }
  const std::size_t nu = B[0].size();
  if (nu < 1 || nu > static_cast<std::size_t>(kLinearMaxInputs)) {
    Fail(field + ".B", "must have 1 to " + std::to_string(kLinearMaxInputs) +
                           " columns, one per input (got " + std::to_string(nu) + ")");
  }
  for (std::size_t r = 0; r < n; ++r) {
    if (B[r].size() != nu) {
      Fail(field + ".B", "row " + std::to_string(r) + " has " + std::to_string(B[r].size()) +
                             " entries, row 0 has " + std::to_string(nu));
    }
    RequireFinite(field + ".B[" + std::to_string(r) + "]", B[r]);
  }
  if (!E.empty() && E.size() != n) {
    Fail(field + ".E",
         "must have n = " + std::to_string(n) + " entries (got " + std::to_string(E.size()) + ")");
  }
  RequireFinite(field + ".E", E);
  if (!x0.empty() && x0.size() != n) {
    Fail(field + ".x0",
         "must have n = " + std::to_string(n) + " entries (got " + std::to_string(x0.size()) + ")");
  }
  RequireFinite(field + ".x0", x0);
  if (!actuator_noise_sd.empty() && actuator_noise_sd.size() != nu) {
    Fail(field + ".actuator_noise_sd", "must have nu = " + std::to_string(nu) +
                                           " entries, one per input (got " +
                                           std::to_string(actuator_noise_sd.size()) + ")");
  }
  for (std::size_t k = 0; k < actuator_noise_sd.size(); ++k) {
    if (!(actuator_noise_sd[k] >= 0.0) || !std::isfinite(actuator_noise_sd[k])) {
      Fail(field + ".actuator_noise_sd[" + std::to_string(k) + "]", "must be finite and >= 0");
    }
  }
  for (const auto& [name, v] :
       {std::pair<const char*, std::int64_t>{"actuator_noise_step_us", actuator_noise_step_us},
        {"substep_us", substep_us}}) {
    if (v < 1 || v > kMaxStep_us) {
      Fail(field + "." + name, "must be in [1, 3600000000] us (got " + std::to_string(v) + ")");
    }
  }
  disturbance.validate(field + ".disturbance");
  if (E.empty() && (!disturbance.steps.empty() || !disturbance.ramps.empty() ||
                    !disturbance.sinusoids.empty())) {
    Fail(field + ".disturbance", "needs the disturbance input column E");
  }
}

LinearPlantConfig linear_plant_config_from_json(const nlohmann::json& j, const std::string& field) {
  proto::JsonFields f(j, field);
  LinearPlantConfig c;
  auto rows = [](const Eigen::MatrixXd& m) {
    std::vector<std::vector<double>> out(static_cast<std::size_t>(m.rows()));
    for (Eigen::Index r = 0; r < m.rows(); ++r) {
      for (Eigen::Index k = 0; k < m.cols(); ++k)
        out[static_cast<std::size_t>(r)].push_back(m(r, k));
    }
    return out;
  };
  const Eigen::MatrixXd A = proto::ReadMatrix(f, "A");
  if (A.rows() != A.cols()) {
    f.Fail("A", "must be square (got " + std::to_string(A.rows()) + " x " +
                    std::to_string(A.cols()) + ")");
  }
  if (A.rows() > kLinearMaxStates) {
    f.Fail("A", "must have at most " + std::to_string(kLinearMaxStates) +
                    " states (got n = " + std::to_string(A.rows()) + ")");
  }
  c.A = rows(A);
  const Eigen::MatrixXd B = proto::ReadMatrix(f, "B");
  if (B.rows() != A.rows()) {
    f.Fail("B", "must have n = " + std::to_string(A.rows()) + " rows, one per state (got " +
                    std::to_string(B.rows()) + ")");
  }
  c.B = rows(B);
  const std::size_t n = c.A.size();
  if (f.Has("E")) c.E = ReadVector(f, "E", n);
  if (f.Has("x0")) c.x0 = ReadVector(f, "x0", n);
  if (f.Has("actuator_noise_sd")) {
    c.actuator_noise_sd = ReadVector(f, "actuator_noise_sd", static_cast<std::size_t>(B.cols()));
  }
  c.actuator_noise_step_us = f.Integer("actuator_noise_step_us", 1000, 1, kMaxStep_us);
  c.substep_us = f.Integer("substep_us", 1000, 1, kMaxStep_us);
  if (f.Has("disturbance")) {
    c.disturbance = disturbance_from_json(f.Raw("disturbance"), f.Path("disturbance"));
  }
  c.seed = static_cast<std::uint64_t>(f.Integer("seed", 1, 0, INT64_MAX));
  f.RejectUnknown();
  c.validate(field);
  return c;
}

namespace {
const LinearPlantConfig& validated(const LinearPlantConfig& c) {
  c.validate();
  return c;
}
}  // namespace

LinearPlant::LinearPlant(const LinearPlantConfig& config)
    : config_(validated(config)),
      n_(config_.n()),
      nu_(config_.nu()),
      with_d_(!config_.E.empty()),
      breakpoints_us_(config_.disturbance.breakpoints_us()),
      smooth_disturbance_(!config_.disturbance.piecewise_constant()),
      x_(config_.x0.empty() ? std::vector<double>(static_cast<std::size_t>(n_), 0.0) : config_.x0),
      u_(static_cast<std::size_t>(nu_), 0.0) {
  const int na = n_ + (with_d_ ? 1 : 0);
  model_.nc = na;
  model_.nd = 0;
  model_.nu = nu_;
  model_.A = control::MatX::Zero(na, na);
  model_.B = control::MatXU::Zero(na, nu_);
  for (int r = 0; r < n_; ++r) {
    const auto ru = static_cast<std::size_t>(r);
    for (int k = 0; k < n_; ++k) model_.A(r, k) = config_.A[ru][static_cast<std::size_t>(k)];
    for (int k = 0; k < nu_; ++k) model_.B(r, k) = config_.B[ru][static_cast<std::size_t>(k)];
    if (with_d_) model_.A(r, n_) = config_.E[ru];
  }
  for (int k = 0; k < nu_; ++k) {
    const double sd = config_.actuator_noise_sd.empty()
                          ? 0.0
                          : config_.actuator_noise_sd[static_cast<std::size_t>(k)];
    noise_.emplace_back(sd, config_.actuator_noise_step_us,
                        derive_seed(config_.seed, static_cast<std::uint64_t>(k + 1)));
    noise_.back().at(0);
  }
}

const control::DiscreteModel& LinearPlant::discrete(std::int64_t h_us) {
  auto it = cache_.find(h_us);
  if (it != cache_.end()) return it->second;
  if (cache_.size() >= kCacheSize) cache_.clear();
  control::DiscreteModel d;
  control::Discretize(model_, static_cast<double>(h_us) * 1e-6, control::Discretization::kZoh, &d);
  return cache_.emplace(h_us, std::move(d)).first->second;
}

bool LinearPlant::advance_to(std::int64_t t_us) {
  if (t_us < t_us_) return false;
  const int na = model_.n();
  control::VecX z(na);
  control::VecU w(nu_);
  const bool noisy =
      std::any_of(noise_.begin(), noise_.end(), [](const HeldNoise& h) { return h.active(); });
  while (t_us_ < t_us) {
    std::int64_t end = t_us;
    if (noisy) end = std::min(end, noise_[0].next_boundary_after(t_us_));
    if (smooth_disturbance_)
      end = std::min(end, (t_us_ / config_.substep_us + 1) * config_.substep_us);
    const auto bp = std::upper_bound(breakpoints_us_.begin(), breakpoints_us_.end(), t_us_);
    if (bp != breakpoints_us_.end()) end = std::min(end, *bp);

    for (int k = 0; k < n_; ++k) z(k) = x_[static_cast<std::size_t>(k)];
    if (with_d_) z(n_) = config_.disturbance.at(0.5e-6 * static_cast<double>(t_us_ + end));
    for (int k = 0; k < nu_; ++k) {
      w(k) = u_[static_cast<std::size_t>(k)] + noise_[static_cast<std::size_t>(k)].current();
    }
    const control::DiscreteModel& d = discrete(end - t_us_);
    const control::VecX zn = d.Phi * z + d.Gamma * w;
    for (int k = 0; k < n_; ++k) x_[static_cast<std::size_t>(k)] = zn(k);
    t_us_ = end;
    for (HeldNoise& h : noise_) h.at(t_us_);
  }
  return true;
}

bool LinearPlant::set_input(const std::vector<double>& u) {
  if (u.size() != u_.size()) return false;
  for (double v : u) {
    if (!std::isfinite(v)) return false;
  }
  u_ = u;
  return true;
}

double LinearPlant::output(const std::vector<double>& c) const {
  double y = 0.0;
  for (std::size_t k = 0; k < c.size() && k < x_.size(); ++k) y += c[k] * x_[k];
  return y;
}

}  // namespace aemc::plant
