// Euler and zero-order-hold discretisation over a variable interval.
#include "aemc/control/discretize.h"

#include <unsupported/Eigen/MatrixFunctions>

namespace aemc::control {

void Discretize(const EmbeddedModel& model, double T_s, Discretization method,
                DiscreteModel* out) {
  const int n = model.n();
  if (method == Discretization::kEuler) {
    out->N = T_s * model.A;
    out->Gamma = T_s * model.B;
  } else if (model.nilpotent) {
    // exp(A T) = sum_{k<n} (A T)^k / k!  exactly, since A^n = 0.
    MatX term = MatX::Identity(n, n);  // (A T)^k / k!
    out->N.setZero(n, n);
    MatX psi = T_s * MatX::Identity(n, n);  // int_0^T exp(A s) ds = sum T^{k+1} A^k/(k+1)!
    for (int k = 1; k < n; ++k) {
      term = (term * model.A) * (T_s / k);
      out->N += term;
      psi += term * (T_s / (k + 1));
    }
    out->Gamma = psi * model.B;
  } else {
    // exp([[A, I], [0, 0]] T) = [[Phi, Psi], [0, I]] with Psi = int_0^T exp(A s) ds; then
    // N = A Psi (no cancellation) and Gamma = Psi B.
    using MatAug = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor,
                                 2 * kMaxStates, 2 * kMaxStates>;
    MatAug aug = MatAug::Zero(2 * n, 2 * n);
    aug.topLeftCorner(n, n) = model.A * T_s;
    aug.topRightCorner(n, n) = MatX::Identity(n, n) * T_s;
    const MatAug e = aug.exp();
    const MatX psi = e.topRightCorner(n, n);
    out->N = model.A * psi;
    out->Gamma = psi * model.B;
  }
  out->Phi = out->N + MatX::Identity(n, n);
}

}  // namespace aemc::control
