// Per-interval discretisation of the embedded model: forward Euler (eq. 3) or exact ZOH.
#pragma once

#include "aemc/control/model.h"

namespace aemc::control {

enum class Discretization : std::uint8_t {
  kEuler,  ///< A_i = I + T A, B_i = T B (paper eq. 3)
  kZoh,    ///< exact zero-order hold: Phi = exp(A T), Gamma = int_0^T exp(A s) ds B
};

/// Discrete model over one interval. N = Phi - I is kept separately, computed without the
/// cancellation of forming Phi and subtracting I, because the complementary eigenvalues
/// gamma = lambda - 1 are tiny for short intervals.
struct DiscreteModel {
  MatX Phi;    ///< n x n
  MatX N;      ///< n x n, Phi - I
  MatXU Gamma; ///< n x nu
};

/// Discretises `model` over T_s seconds. Nilpotent models (integrator chains) use the exact
/// finite series; others the matrix exponential of an augmented matrix (Eigen's
/// unsupported MatrixFunctions). @pre T_s > 0 and finite.
void Discretize(const EmbeddedModel& model, double T_s, Discretization method, DiscreteModel* out);

}  // namespace aemc::control
