// Eq. 18 solve, per-interval state feedback and the saturated command.
#include "aemc/control/control_law.h"

#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

DisturbanceRejection SolveDisturbanceRejection(const EmbeddedModel& model) {
  const int nc = model.nc, nd = model.nd, nu = model.nu;
  const Eigen::MatrixXd Ac = model.Ac(), Hc = model.Hc(), Ad = model.Ad();
  const Eigen::MatrixXd Bc = model.Bc(), Fc = model.Fc();
  const Eigen::Index nf = Fc.rows();
  const Eigen::Index unknowns = nc * nd + nu * nd;
  const Eigen::Index eqs = nc * nd + nf * nd;
  Eigen::MatrixXd S = Eigen::MatrixXd::Zero(eqs, unknowns);
  Eigen::VectorXd rhs = Eigen::VectorXd::Zero(eqs);
  const Eigen::MatrixXd Inc = Eigen::MatrixXd::Identity(nc, nc);
  const Eigen::MatrixXd Ind = Eigen::MatrixXd::Identity(nd, nd);
  // vec(A_c Q) = (I (x) A_c) vec Q; vec(Q A_d) = (A_d^T (x) I) vec Q; vec(B_c M) = (I (x) B_c) vec M
  for (Eigen::Index i = 0; i < nd; ++i) {
    for (Eigen::Index j = 0; j < nd; ++j) {
      S.block(i * nc, j * nc, nc, nc) = Ind(i, j) * Ac - Ad(j, i) * Inc;
      S.block(i * nc, nc * nd + j * nu, nc, nu) = Ind(i, j) * Bc;
      S.block(nc * nd + i * nf, j * nc, nf, nc) = Ind(i, j) * Fc;
    }
  }
  rhs.head(nc * nd) = Eigen::Map<const Eigen::VectorXd>(Hc.data(), nc * nd);
  const Eigen::VectorXd sol = S.completeOrthogonalDecomposition().solve(rhs);
  const double scale = std::max(1.0, rhs.cwiseAbs().maxCoeff());
  const double residual = (S * sol - rhs).cwiseAbs().maxCoeff();
  if (!(residual <= 1e-9 * scale)) {
    std::ostringstream os;
    os << "eq. 18 (H_c + Q A_d = A_c Q + B_c M, F_c Q = 0) has no solution for this model: "
          "residual "
       << residual << "; the disturbance is not rejectable at the performance output F";
    throw std::invalid_argument(os.str());
  }
  DisturbanceRejection dr;
  dr.Q = Eigen::Map<const Eigen::MatrixXd>(sol.data(), nc, nd);
  dr.M = Eigen::Map<const Eigen::MatrixXd>(sol.data() + nc * nd, nu, nd);
  dr.residual = residual;
  return dr;
}

ControlLaw::ControlLaw(const EmbeddedModel& model, const ControlLawConfig& config)
    : model_(model), config_(config) {
  ValidateEigenvalues(config.eigenvalues_rad_s, model.nc, config.mapping,
                      "control.eigenvalues_rad_s");
  if (config_.u_min.size() == 0) config_.u_min = VecU::Constant(model.nu, -1e300);
  if (config_.u_max.size() == 0) config_.u_max = VecU::Constant(model.nu, 1e300);
  if (config_.u_min.size() != model.nu || config_.u_max.size() != model.nu) {
    throw std::invalid_argument("control: u_min/u_max must have " + std::to_string(model.nu) +
                                " entries");
  }
  for (int i = 0; i < model.nu; ++i) {
    if (!(config_.u_min(i) <= config_.u_max(i))) {
      std::ostringstream os;
      os << "control: u_min[" << i << "] = " << config_.u_min(i) << " > u_max[" << i
         << "] = " << config_.u_max(i);
      throw std::invalid_argument(os.str());
    }
  }
  s_.resize(model.nc);
  for (int k = 0; k < model.nc; ++k) s_(k) = config.eigenvalues_rad_s[static_cast<size_t>(k)];
  // A model without its own S(T) (FromMatrices leaves S = I) gets the structural input
  // scaling of (A_c, B_c): placement in these coordinates stays well conditioned down to
  // T = 1 us, where unscaled the controllability matrix spans T^1..T^nc times the states'
  // units (poles.h, InputScaling).
  own_scaling_ = (model.scale_order.array() == 0).all() && (model.scale_gain.array() == 1.0).all();
  const int unreached = InputScaling(model.Ac(), model.Bc(), &scaling_);
  if (unreached >= 0) {
    throw std::invalid_argument("control: the model's (A_c, B_c) is not controllable: state " +
                                std::to_string(unreached) +
                                " is reached by no column of B, directly or through A_c");
  }
  double best = 0.0;
  for (double T : {1e-5, 1e-3, 0.1}) {
    DiscreteModel dm;
    Discretize(model, T, config.discretization, &dm);
    const VecX S = ScalingAt(T);
    const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N.topLeftCorner(model.nc, model.nc) *
                    S.asDiagonal();
    if (model.nu == 1) {
      best =
          std::max(best, PlacementPivotRatio(
                             Nt, S.cwiseInverse().cwiseProduct(dm.Gamma.topRows(model.nc).col(0))));
      if (own_scaling_) {  // ComputeGains' fallback
        best = std::max(best, PlacementPivotRatio(dm.N.topLeftCorner(model.nc, model.nc),
                                                  dm.Gamma.topRows(model.nc).col(0)));
      }
    } else {
      const MatXU Gt = S.cwiseInverse().asDiagonal() * dm.Gamma.topRows(model.nc);
      best = std::max(best, PlacementPivotRatioMulti(Nt, Gt));
      if (own_scaling_) {
        best = std::max(best, PlacementPivotRatioMulti(dm.N.topLeftCorner(model.nc, model.nc),
                                                       dm.Gamma.topRows(model.nc)));
      }
    }
  }
  if (!(best > kMinPivotRatio)) {
    std::ostringstream os;
    os << "control: the model's (A_c, B_c) is not controllable (placement pivot ratio " << best
       << " at best, at T = 1e-5, 1e-3, 0.1 s)";
    throw std::invalid_argument(os.str());
  }
  dr_ = SolveDisturbanceRejection(model);
  if (model.nu > 1) MapAxes();
}

void ControlLaw::MapAxes() {
  const int nc = model_.nc, nu = model_.nu;
  const MatYX Fc = model_.Fc();
  if (Fc.rows() != nu) {
    throw std::invalid_argument("control: a model with nu = " + std::to_string(nu) +
                                " inputs needs one performance output (row of F) per input, one "
                                "reference axis each; F has " +
                                std::to_string(Fc.rows()) + " rows");
  }
  const MatX Ac = model_.Ac();
  axes_.resize(static_cast<std::size_t>(nu));
  for (int i = 0; i < nu; ++i) {
    Axis& a = axes_[static_cast<std::size_t>(i)];
    for (int k = 0; k < nc; ++k) {
      if (Fc(i, k) == 0.0) continue;
      if (a.pos >= 0) {
        throw std::invalid_argument("control: F row " + std::to_string(i) +
                                    " must select one controllable state (the axis' position); "
                                    "it has several non-zero entries");
      }
      a.pos = k;
      a.f = Fc(i, k);
    }
    // The rate: the one other state the position integrates (A_c(pos, rate) != 0).
    int others = 0;
    for (int k = 0; k < nc; ++k) {
      if (k != a.pos && Ac(a.pos, k) != 0.0) {
        a.rate = k;
        ++others;
      }
    }
    if (others != 1 || Ac(a.pos, a.pos) != 0.0) a.rate = -1;
    if (a.rate >= 0) a.g = Ac(a.pos, a.rate);
  }
  // Acceleration feedforward: B_r u_ref = a / (f g) - A_r x_ref on the rate rows, when every
  // axis has a rate and B_r (nu x nu) is invertible; else u_ref = 0 (feedback alone).
  bool all_rates = true;
  for (const Axis& a : axes_) all_rates = all_rates && a.rate >= 0;
  if (!all_rates) return;
  Eigen::MatrixXd Br(nu, nu);
  for (int i = 0; i < nu; ++i) Br.row(i) = model_.B.row(axes_[static_cast<std::size_t>(i)].rate);
  Eigen::FullPivLU<Eigen::MatrixXd> lu(Br);
  if (!lu.isInvertible()) return;
  feedforward_ = lu.inverse();
}

void ControlLaw::ReferenceState(const ReferenceSample* refs, VecX* x_ref, VecU* u_ref) const {
  const int n = model_.n(), nu = model_.nu;
  x_ref->setZero(n);
  u_ref->setZero(nu);
  if (nu == 1) {
    // The reference drives the first two controllable states as position and rate.
    const ReferenceSample& ref = refs[0];
    (*x_ref)(0) = ref.p;
    if (model_.nc >= 2) {
      (*x_ref)(1) = ref.v;
      if (model_.B(1, 0) != 0.0) (*u_ref)(0) = ref.a / model_.B(1, 0);
    }
    return;
  }
  VecU acc(nu);
  for (int i = 0; i < nu; ++i) {
    const Axis& a = axes_[static_cast<std::size_t>(i)];
    (*x_ref)(a.pos) = refs[i].p / a.f;
    if (a.rate >= 0) {
      (*x_ref)(a.rate) = refs[i].v / (a.f * a.g);
      acc(i) = refs[i].a / (a.f * a.g);
    }
  }
  if (feedforward_.size() == 0) return;
  for (int i = 0; i < nu; ++i) {
    acc(i) -= model_.A.row(axes_[static_cast<std::size_t>(i)].rate).dot(*x_ref);
  }
  u_ref->noalias() = feedforward_ * acc;
}

double ControlLaw::AxisPosition(int axis, const VecX& x) const {
  if (model_.nu == 1) return x(0);
  const Axis& a = axes_[static_cast<std::size_t>(axis)];
  return a.f * x(a.pos);
}

VecX ControlLaw::ScalingAt(double T_s) const {
  return own_scaling_ ? scaling_.At(T_s) : VecX(model_.scaling(T_s).head(model_.nc));
}

void ControlLaw::ComputeGains(double T_s, ControlGains* g) const {
  const int nc = model_.nc;
  g->T_s = T_s;
  g->clamped = MapEigenvalues(s_, T_s, config_.mapping, &g->gamma);
  DiscreteModel dm;
  Discretize(model_, T_s, config_.discretization, &dm);
  // Place in scaled coordinates x_c = S x_tilde; K = K_t S^-1.
  const VecX S = ScalingAt(T_s);
  const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N.topLeftCorner(nc, nc) * S.asDiagonal();
  if (model_.nu > 1) {
    const MatXU Gt = S.cwiseInverse().asDiagonal() * dm.Gamma.topRows(nc);
    MatUX Kt;
    g->ok = PlaceStateFeedbackMulti(Nt, Gt, g->gamma, &Kt);
    if (g->ok) {
      g->K = Kt * S.cwiseInverse().asDiagonal();
    } else if (own_scaling_) {
      g->ok =
          PlaceStateFeedbackMulti(dm.N.topLeftCorner(nc, nc), dm.Gamma.topRows(nc), g->gamma, &Kt);
      if (g->ok) g->K = Kt;
    }
    return;
  }
  const VecX bt = S.cwiseInverse().cwiseProduct(dm.Gamma.topRows(nc).col(0));
  RowVecX Kt;
  g->ok = PlaceStateFeedback(Nt, bt, g->gamma, &Kt);
  if (g->ok) {
    g->K = Kt.cwiseProduct(S.cwiseInverse().transpose());
  } else if (own_scaling_) {
    // S(T) ~ T^d_i is right for short intervals; at long ones a fast stable mode saturates
    // and the unscaled pair may be the better conditioned: never refuse what S = I places.
    g->ok = PlaceStateFeedback(dm.N.topLeftCorner(nc, nc), dm.Gamma.topRows(nc).col(0),
                               g->gamma, &Kt);
    if (g->ok) g->K = Kt;
  }
}

bool ControlLaw::Command(const ControlGains& g, const VecX& x_hat, const VecX& x_ref,
                         const VecU& u_ref, VecU* u) const {
  const int nc = model_.nc, nd = model_.nd;
  const VecX xd = x_hat.tail(nd);
  const VecX ec = x_ref.head(nc) - (x_hat.head(nc) + dr_.Q * xd);
  *u = u_ref;
  if (model_.nu == 1) {
    const RowVecX k = g.K.row(0);
    (*u)(0) += k.dot(ec);
  } else {
    *u += g.K * ec;
  }
  *u -= dr_.M * xd;
  bool saturated = false;
  for (int i = 0; i < model_.nu; ++i) {
    if ((*u)(i) > config_.u_max(i)) {
      (*u)(i) = config_.u_max(i);
      saturated = true;
    } else if ((*u)(i) < config_.u_min(i)) {
      (*u)(i) = config_.u_min(i);
      saturated = true;
    }
  }
  return saturated;
}

}  // namespace aemc::control
