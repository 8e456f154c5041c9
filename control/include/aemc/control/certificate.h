// Design certificate: the frozen-interval closed loop of the real system, checked over a log
// grid of the accepted intervals. Set-up only (it allocates); see certificate.cpp for the model.
#pragma once

#include <string>
#include <vector>

#include "aemc/control/controller_unit.h"

namespace aemc::control {

/// The closed loop at one frozen interval T: every measurement T after the previous one, the
/// command computed from it and applied at its stamp (zero delay), held for T.
struct FrozenLoop {
  double T_s = 0.0;
  /// Sensor channel measured (each channel alone at T); -1: the nominal fusion cycle (the
  /// channels' nominal rates in stamp order, intervals scaled to mean T; without rates every
  /// channel once in turn, each T after the previous); radius and eigenvalues per step.
  int channel = 0;
  bool placed = false;   ///< ESO and control gains placed; false: nothing below is meaningful
  /// Eigenvalues lambda of the joint (plant state, estimate[, p]) matrix: nc + ESO order (up
  /// to 15, more than a CVecX holds: a heap vector, the certificate is not on the hot path).
  Eigen::VectorXcd eigenvalues;
  /// gamma = lambda - 1 of the same, computed from the complementary matrix without the
  /// cancellation of forming lambda first (what the eigenvalues are compared on near 1).
  Eigen::VectorXcd gamma;
  double radius = 0.0;   ///< spectral radius max |lambda|
  double margin = 0.0;   ///< 1 - radius, computed from gamma (accurate when radius ~ 1)
  bool stable = false;   ///< margin above the tolerance (see kCertificateMarginRel)
};

/// A mode counts as stable when its margin 1 - |lambda| exceeds this fraction of s_min T,
/// where s_min is the slowest requested continuous eigenvalue: a designed mode has a margin
/// of about |s| T near T -> 0, so this only catches modes that sit on the unit circle
/// (uncontrollable or unobservable integrators, margin ~ 0 up to rounding), never a designed
/// one; an absolute 1 - 1e-9 would reject slow designs at 1 us for no reason.
inline constexpr double kCertificateMarginRel = 1e-6;

/// Builds the frozen-interval loop at T_s for sensor channel `channel` (-1: the fusion cycle)
/// and computes its eigenvalues. @throws std::invalid_argument if the config is invalid (as
/// ControllerUnit) or the channel out of range.
FrozenLoop AnalyzeFrozenLoop(const ControllerConfig& config, double T_s, int channel);

/// lo, lo 10^(1/k), lo 10^(2/k), ... below hi, then hi: k points per decade plus both ends.
std::vector<double> CertificateGrid(double lo_s, double hi_s, int points_per_decade);

struct CertificateReport {
  bool certified = false;
  double lo_s = 0.0, hi_s = 0.0;  ///< the grid's ends
  std::vector<FrozenLoop> points; ///< every grid point, every channel row
  double worst_T_s = 0.0;         ///< largest radius found
  double worst_radius = 0.0;
  int worst_channel = 0;
  /// First unstable (or unplaced) grid point, if any, and the radius there.
  double first_bad_T_s = 0.0;
  double first_bad_radius = 0.0;
  /// Longest stable T below first_bad_T_s, bisected between grid points (0 if the grid's
  /// first point already fails).
  double stable_below_s = 0.0;
  /// Why it failed, e.g. "closed loop unstable at T = 0.0316 s (spectral radius 1.14); ...";
  /// empty when certified.
  std::string message;
};

/// Checks the frozen-interval loop on CertificateGrid(max(min_interval_s, 1e-6),
/// max_interval_s, points_per_decade) for every sensor channel alone, or, when some channel
/// sees only part of the state (Eso::channels_full() false) or several see the whole state
/// (Eso::channels_fused(): one fused design), for the nominal fusion cycle. A necessary
/// condition: intervals that change from step to step, a command delay, periodic execution and
/// saturation are not modelled (docs/results.md, "Design certificate", has an interval pattern that
/// diverges although every frozen loop is stable). @throws std::invalid_argument for an invalid
/// config (as ControllerUnit) or points_per_decade < 1.
CertificateReport CertifyDesign(const ControllerConfig& config, int points_per_decade = 8);

}  // namespace aemc::control
