// Eq. 18 solve, per-interval state feedback and the saturated command.
#include "aemc/control/control_law.h"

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
  if (model.nu != 1) {
    throw std::invalid_argument("control: model has nu = " + std::to_string(model.nu) +
                                " inputs; pole placement is implemented for a single input");
  }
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
    best = std::max(best, PlacementPivotRatio(Nt, S.cwiseInverse().cwiseProduct(
                                                       dm.Gamma.topRows(model.nc).col(0))));
    if (own_scaling_) {  // ComputeGains' fallback
      best = std::max(best, PlacementPivotRatio(dm.N.topLeftCorner(model.nc, model.nc),
                                                dm.Gamma.topRows(model.nc).col(0)));
    }
  }
  if (!(best > kMinPivotRatio)) {
    std::ostringstream os;
    os << "control: the model's (A_c, B_c) is not controllable (placement pivot ratio " << best
       << " at best, at T = 1e-5, 1e-3, 0.1 s)";
    throw std::invalid_argument(os.str());
  }
  dr_ = SolveDisturbanceRejection(model);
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
  (*u)(0) += g.K.dot(ec);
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
