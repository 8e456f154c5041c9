// Disturbance-rejecting control law, eqs. 15-18, with K(T_i) placed per interval.
#pragma once

#include <vector>

#include "aemc/control/discretize.h"
#include "aemc/control/model.h"
#include "aemc/control/poles.h"
#include "aemc/control/reference.h"

namespace aemc::control {

/// Solution of eq. 18: H_c + Q A_d = A_c Q + B_c M, F_c Q = 0.
struct DisturbanceRejection {
  MatX Q;                ///< nc x nd
  MatUX M;               ///< nu x nd
  double residual = 0;   ///< max-abs residual of the defining equations
};

/// Solves eq. 18 in Kronecker form: [I (x) A_c - A_d^T (x) I, I (x) B_c; I (x) F_c, 0]
/// [vec Q; vec M] = [vec H_c; 0], by a rank-revealing least-squares solve.
/// Eq. 18 is T-independent under Euler (T cancels) and is solved once from the continuous
/// matrices. @throws std::invalid_argument if the system has no exact solution (residual
/// above 1e-9 relative), i.e. the disturbance cannot be rejected at the performance output.
DisturbanceRejection SolveDisturbanceRejection(const EmbeddedModel& model);

struct ControlLawConfig {
  Discretization discretization = Discretization::kZoh;
  EigenMapConfig mapping;
  /// Continuous control eigenvalues [rad/s], nc of them.
  ContinuousEigenvalues eigenvalues_rad_s;
  /// Command limits, per input [command units]; the saturated command is what the observer sees.
  VecU u_min;
  VecU u_max;
};

struct ControlGains {
  double T_s = 0.0;
  MatUX K;          ///< nu x nc
  CVecX gamma;      ///< complementary discrete control eigenvalues
  int clamped = 0;
  bool ok = false;
};

class ControlLaw {
 public:
  /// Several inputs are placed by PlaceStateFeedbackMulti (poles.h); such a model needs one
  /// row of F per input, each selecting one controllable state: the position of that input's
  /// reference axis (ReferenceState).
  /// @throws std::invalid_argument for wrong eigenvalue counts, a multi-input model whose F
  ///         does not give one position per input, u_min/u_max of the wrong size or with u_min >
  ///         u_max, or a model whose (A_c, B_c) is not controllable (a state B never reaches, or
  ///         placement numerically impossible at T = 1e-5, 1e-3 and 0.1 s).
  ControlLaw(const EmbeddedModel& model, const ControlLawConfig& config);

  /// K(T_s) by pole placement of (A_c, B_c) discretised over T_s: Ackermann for one input,
  /// Luenberger's canonical form for several (poles.h). No heap allocation.
  void ComputeGains(double T_s, ControlGains* g) const;

  /// u = u_ref + K e_c - M x_d with e_c = x_ref - (x_c + Q x_d), then saturation.
  /// Returns true if the command was saturated.
  bool Command(const ControlGains& g, const VecX& x_hat, const VecX& x_ref, const VecU& u_ref,
               VecU* u) const;

  /// x_ref and u_ref from one reference sample per axis (refs[0..nu-1]). One input: the
  /// first two controllable states are position and rate, u_ref = a / B(1, 0) (unchanged).
  /// Several: axis i's position is the state F row i selects (x_ref = p / f), its rate the
  /// one other state that position integrates (x_ref = v / (f g), g = A(pos, rate)), and
  /// u_ref solves the rate rows B_r u_ref = a / (f g) - A_r x_ref (0 if B_r is singular or
  /// an axis has no rate). No heap allocation.
  void ReferenceState(const ReferenceSample* refs, VecX* x_ref, VecU* u_ref) const;
  /// Axis `axis`'s position in an estimate x (the reference's start). One input: x(0).
  double AxisPosition(int axis, const VecX& x) const;

  const DisturbanceRejection& rejection() const { return dr_; }
  const ControlLawConfig& config() const { return config_; }

 private:
  EmbeddedModel model_;
  ControlLawConfig config_;
  // S(T) of the placement: the model's own (chain factories) or the input scaling of
  // (A_c, B_c), chosen at construction.
  VecX ScalingAt(double T_s) const;

  void MapAxes();
  struct Axis {
    int pos = -1;   // controllable state of the position
    int rate = -1;  // state the position integrates, -1 if none
    double f = 1.0, g = 1.0;
  };
  std::vector<Axis> axes_;  // nu > 1 only
  MatUU feedforward_;       // B_r^-1, empty if none

  DisturbanceRejection dr_;
  CVecX s_;
  bool own_scaling_ = false;  // the model carries no S(T): scaling_ is used
  TimeScaling scaling_;
};

}  // namespace aemc::control
