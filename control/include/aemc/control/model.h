// Continuous embedded model {A, B, C, G, F} split into controllable and disturbance parts.
#pragma once

#include <string>

#include "aemc/control/types.h"

namespace aemc::control {

/// Continuous-time embedded model (paper eqs. 4-8).
///
/// State x = [x_c; x_d] with n_c controllable and n_d disturbance states:
///   dx/dt = A x + B u + G w,   y = C x,   z = F x (performance output, F = [F_c 0]).
/// A = [[A_c, H_c], [0, A_d]], B = [B_c; 0]. The disturbance x_d is expressed in command units
/// for the matched factories below, so that eq. 18 gives Q = 0 and M = I.
///
/// For time-scaled numerics the model carries a diagonal state scaling S(T) with
/// S_ii = scale_gain_i / T^scale_order_i: in x = S x_tilde the discrete matrices of an
/// integrator chain do not depend on T, which keeps pole placement well conditioned from
/// T = 1e-4 s to 1 s. Generic models leave S = I here: the ESO and the control law then derive
/// their own S(T) from the model's structure (poles.h, TimeScaling).
struct EmbeddedModel {
  int nc = 0;  ///< controllable states
  int nd = 0;  ///< disturbance states
  int nu = 0;  ///< commands
  int ny = 0;  ///< measured outputs (all sensor channels stacked)
  int nw = 0;  ///< noise inputs
  MatX A;      ///< n x n
  MatXU B;     ///< n x nu
  MatYX C;     ///< ny x n
  MatX G;      ///< n x nw
  MatYX F;     ///< nf x n, performance output; F's disturbance columns must be zero
  VecX scale_gain;                 ///< n, see above
  Eigen::Matrix<int, Eigen::Dynamic, 1, 0, kMaxStates, 1> scale_order;  ///< n
  bool nilpotent = false;  ///< A^n = 0: exact ZOH by a finite series (integrator chains)
  bool chain3 = false;     ///< the 3-state chain (position, rate, disturbance) of eqs. 19-20

  int n() const { return nc + nd; }
  MatX Ac() const { return A.topLeftCorner(nc, nc); }
  MatX Hc() const { return A.topRightCorner(nc, nd); }
  MatX Ad() const { return A.bottomRightCorner(nd, nd); }
  MatXU Bc() const { return B.topRows(nc); }
  MatYX Fc() const { return F.leftCols(nc); }

  /// Diagonal of S(T) (see above). @pre T > 0.
  VecX scaling(double T_s) const;

  /// Builds a model from matrices, checking every dimension and the block structure.
  /// @throws std::invalid_argument naming the matrix, its size and the expected size, or the
  ///         offending entry (non-zero A_dc / B_d / F_d block, non-finite entry).
  static EmbeddedModel FromMatrices(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B,
                                    const Eigen::MatrixXd& C, const Eigen::MatrixXd& G,
                                    const Eigen::MatrixXd& F, int nc);
};

/// Mass m [kg] pushed by force u [N] with a force disturbance d [N] (Table II):
/// states (position [m], velocity [m/s], d [N]); dp = v, dv = (u + d)/m, dd = w.
/// @throws std::invalid_argument if mass_kg is not finite and > 0.
EmbeddedModel MakeMassModel(double mass_kg);

/// Rotary inertia J [kg m^2] driven by torque u [N m] with a torque disturbance (Table I,
/// eqs. 19-20 with the disturbance in torque units): states (theta [rad], omega [rad/s], d [N m]).
/// @throws std::invalid_argument if inertia is not finite and > 0.
EmbeddedModel MakeRotaryModel(double inertia_kg_m2);

}  // namespace aemc::control
