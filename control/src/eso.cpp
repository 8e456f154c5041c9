// Per-interval ESO gain design and propagation.
#include "aemc/control/eso.h"

#include "small_kernels.h"

#include <Eigen/LU>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

Eso::Eso(const EmbeddedModel& model, const EsoConfig& config) : model_(model), config_(config) {
  const int n = model.n();
  order_ = config.kind == EsoKind::kStatic ? n : n + 1;
  ValidateEigenvalues(config.eigenvalues_rad_s, order_, config.mapping, "eso.eigenvalues_rad_s");
  if (config.kind == EsoKind::kDynamic && !model.chain3) {
    throw std::invalid_argument(
        "eso.kind = dynamic: the dynamic noise-feedback ESO (eqs. 22-27) needs the 3-state "
        "(position, rate, disturbance) chain model");
  }
  s_.resize(order_);
  for (int k = 0; k < order_; ++k) s_(k) = config.eigenvalues_rad_s[static_cast<size_t>(k)];
  // A model without its own S(T) (FromMatrices leaves S = I) gets the structural output
  // scaling of each sensor row: placement in these coordinates stays well conditioned down
  // to T = 1 us, where unscaled the observability matrix spans T^0..T^(n-1) times the
  // states' units (poles.h, OutputScaling).
  own_scaling_ = (model.scale_order.array() == 0).all() && (model.scale_gain.array() == 1.0).all();
  if (own_scaling_) {
    for (int r = 0; r < model.ny; ++r) OutputScaling(model.A, model.C.row(r), &row_scaling_[r]);
  }
  TimeScaling all;
  const int unseen = OutputScaling(model.A, model.C, &all);
  if (unseen >= 0) {
    throw std::invalid_argument("eso: the model's (A, C) is not observable: state " +
                                std::to_string(unseen) +
                                " is seen by no row of C, directly or through A");
  }
  const double tc = config.gain_interval_max_s;
  if (!(std::isfinite(tc) && tc >= 0.0)) {
    std::ostringstream os;
    os << "eso.gain_interval_max_s = " << tc << ": must be finite and >= 0 (0 = off)";
    throw std::invalid_argument(os.str());
  }
  const double gap = config.gain_gap_min_s;
  // Without T_c (0, off) the gap minimum has no effect, so one knob turns the rule off.
  if (!(std::isfinite(gap) && gap >= 0.0 && (gap == 0.0 || tc == 0.0 || gap >= tc))) {
    std::ostringstream os;
    os << "eso.gain_gap_min_s = " << gap << ": must be 0 or >= eso.gain_interval_max_s = " << tc;
    throw std::invalid_argument(os.str());
  }
  if (config.kind == EsoKind::kDynamic) return;
  // The static ESO places with one row at a time: some row must make the pair numerically
  // observable (the same test as the per-interval placement).
  double best = 0.0;
  for (double T : {1e-5, 1e-3, 0.1}) {
    DiscreteModel dm;
    Discretize(model, T, config.discretization, &dm);
    for (int r = 0; r < model.ny; ++r) {
      const VecX S = ScalingAt(T, r);
      const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N * S.asDiagonal();
      const VecX ct = model.C.row(r).transpose().cwiseProduct(S);
      best = std::max(best, PlacementPivotRatio(Nt.transpose(), ct));
      if (own_scaling_) {  // ComputeGains' fallback
        best = std::max(best, PlacementPivotRatio(dm.N.transpose(), model.C.row(r).transpose()));
      }
    }
  }
  if (!(best > kMinPivotRatio)) {
    std::ostringstream os;
    os << "eso: the model's (A, C) is not observable from any single row of C (placement "
          "pivot ratio "
       << best << " at best, at T = 1e-5, 1e-3, 0.1 s)";
    throw std::invalid_argument(os.str());
  }
}

VecX Eso::ScalingAt(double T_s, int row) const {
  return own_scaling_ ? row_scaling_[row].At(T_s) : model_.scaling(T_s);
}

void Eso::ComputeGains(double T_s, int c_row, EsoGains* g) const {
  const double tc = config_.gain_interval_max_s;
  if (tc > 0.0 && T_s > tc && T_s > config_.gain_gap_min_s) {
    // Loss-aware: gains placed for the model over T (the gap) with the per-step eigenvalues
    // mapped at T_c, so the sample after lost ones is corrected like a regular sample instead
    // of being trusted for a (k+1)-period step; a frozen interval T > T_c keeps its requested
    // eigenvalues (inside the unit circle): the design certificate still holds.
    PlaceGainsWith(T_s, tc, c_row, g);
    return;
  }
  PlaceGains(T_s, c_row, g);
}

void Eso::PlaceGains(double T_s, int c_row, EsoGains* g) const {
  PlaceGainsWith(T_s, T_s, c_row, g);
}

void Eso::PlaceGainsWith(double T_s, double T_map, int c_row, EsoGains* g) const {
  const int n = model_.n();
  g->T_s = T_s;
  g->clamped = MapEigenvalues(s_, T_map, config_.mapping, &g->gamma);
  g->Lp.setZero(n);
  g->beta = 0.0;
  if (config_.kind == EsoKind::kDynamic) {
    const VecX S = model_.scaling(T_s);
    // Characteristic polynomial of the error dynamics in gamma (normalised chain, x_tilde =
    // (p, T v, T^2 d / m)):  gamma^4 + beta gamma^3 + l0' gamma^2 + (beta l0' + l1 + m0) gamma
    // + beta l1 with l0' = l0 (Euler) or l0 + l1/2 (ZOH, from the T^2/2 term of Phi).
    // Matching prod (gamma - gamma_k) = gamma^4 + c3 gamma^3 + ... + c0 gives, in order:
    const VecX c = MonicFromRoots(g->gamma);
    const double beta = c(3);
    const double l1 = c(0) / beta;
    const double l0p = c(2);
    const double m0 = c(1) - beta * l0p - l1;
    const double l0 = config_.discretization == Discretization::kZoh ? l0p - 0.5 * l1 : l0p;
    g->beta = beta;
    g->L.setZero(n);
    g->L(1) = S(1) * l0;
    g->L(2) = S(2) * l1;
    g->Lp(1) = S(1) * m0;
    g->ok = beta > 0.0;
    return;
  }
  DiscreteModel dm;
  Discretize(model_, T_s, config_.discretization, &dm);
  // Place in scaled coordinates x = S x_tilde, where the pair is well conditioned; L = S L_t.
  const VecX S = ScalingAt(T_s, c_row);
  const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N * S.asDiagonal();
  const RowVecX ct = model_.C.row(c_row).cwiseProduct(S.transpose());
  VecX Lt;
  g->ok = PlaceObserver(Nt, ct, g->gamma, &Lt);
  if (g->ok) {
    g->L = S.cwiseProduct(Lt);
  } else if (own_scaling_) {
    // S(T) ~ T^-o_i is right for short intervals; at long ones a fast stable mode saturates
    // and the unscaled pair may be the better conditioned: never refuse what S = I places.
    g->ok = PlaceObserver(dm.N, model_.C.row(c_row), g->gamma, &Lt);
    if (g->ok) g->L = Lt;
  }
}

void Eso::Propagate(const DiscreteModel& dm, const EsoGains& g, const VecX& du,
                    EsoState* s) const {
  internal::MulVec(dm.Phi, &s->x);
  s->x += du + g.L * s->e + g.Lp * s->p;
  if (config_.kind == EsoKind::kDynamic) s->p = (1.0 - g.beta) * s->p + s->e;
}

bool Eso::Filter(const DiscreteModel& dm, const EsoGains& g, const EsoState& s,
                 VecX* x) const {
  const int n = model_.n();
  VecX z = g.L * s.e;
  if (config_.kind == EsoKind::kDynamic) z += g.Lp * s.p;
  VecX w(n);
  bool upper = true;
  for (int j = 0; j < n - 1 && upper; ++j) {
    for (int i = j + 1; i < n; ++i) upper = upper && dm.Phi(i, j) == 0.0;
  }
  if (upper) {
    // Upper triangular (every integrator chain, ZOH and Euler: unit diagonal): back
    // substitution, backward stable without scaling or pivoting.
    for (int i = n - 1; i >= 0; --i) {
      const double d = dm.Phi(i, i);
      double r = z(i), row_max = std::abs(d);
      for (int j = i + 1; j < n; ++j) {
        r -= dm.Phi(i, j) * w(j);
        row_max = std::max(row_max, std::abs(dm.Phi(i, j)));
      }
      if (!(std::abs(d) > 1e-12 * row_max)) return false;
      w(i) = r / d;
    }
  } else {
    // General Phi: solve Phi_tilde w_tilde = z_tilde in x = S x_tilde, Phi_tilde = S^-1 Phi S.
    const VecX S = model_.scaling(g.T_s);
    const MatX Pt = S.cwiseInverse().asDiagonal() * dm.Phi * S.asDiagonal();
    const Eigen::FullPivLU<MatX> lu(Pt);
    const double big = lu.maxPivot();
    const double small = lu.matrixLU().diagonal().cwiseAbs().minCoeff();
    if (!(big > 0.0) || !(small > 1e-12 * big)) return false;
    w = S.cwiseProduct(VecX(lu.solve(VecX(z.cwiseQuotient(S)))));
  }
  if (!w.allFinite()) return false;
  *x = s.x + w;
  return true;
}

MatX Eso::ErrorMatrix(const DiscreteModel& dm, const EsoGains& g, int c_row) const {
  const int n = model_.n();
  MatX m = MatX::Zero(order_, order_);
  m.topLeftCorner(n, n) = dm.Phi - g.L * model_.C.row(c_row);
  if (config_.kind == EsoKind::kDynamic) {
    // error eps = x - x_hat, e = c eps: eps+ = (Phi - L c) eps - Lp p; p+ = c eps + (1-beta) p
    m.topRightCorner(n, 1) = -g.Lp;
    m.bottomLeftCorner(1, n) = model_.C.row(c_row);
    m(n, n) = 1.0 - g.beta;
  }
  return m;
}

}  // namespace aemc::control
