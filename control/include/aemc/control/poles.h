// Eigenvalue mapping per interval and pole placement (Ackermann, complementary form).
#pragma once

#include <vector>

#include "aemc/control/types.h"

namespace aemc::control {

/// How fixed continuous eigenvalues s_k become discrete ones for an interval T.
enum class EigenMapping : std::uint8_t {
  kEulerComplementary,  ///< gamma = s T (lambda = 1 + gamma), clamped at |gamma| <= gamma_max
  kExact,               ///< lambda = exp(s T), gamma = expm1(s T); never clamped
};

struct EigenMapConfig {
  EigenMapping kind = EigenMapping::kExact;
  /// Euler only: largest |gamma|. Beyond it, gamma = gamma_max s / |s| (the paper's "set to the
  /// maximum possible"). 1 puts a real pole at lambda = 0, the fastest discrete pole. Must
  /// satisfy gamma_max < 2 zeta for every eigenvalue, so that the clamped pole stays strictly
  /// inside the unit circle (|1 + gamma|^2 = 1 - 2 zeta |gamma| + |gamma|^2).
  double gamma_max = 1.0;
};

/// Continuous design eigenvalues [rad/s], complex ones in conjugate pairs.
using ContinuousEigenvalues = std::vector<std::complex<double>>;

/// Checks a set of continuous eigenvalues for a mapping: non-empty, finite, Re s < 0, complex
/// values in conjugate pairs, size == expected_count, and for the Euler mapping
/// 0 < gamma_max < 2 zeta for each. @throws std::invalid_argument naming `field` and the value.
void ValidateEigenvalues(const ContinuousEigenvalues& s, int expected_count,
                         const EigenMapConfig& map, const char* field);

/// Complementary discrete eigenvalues gamma_k = lambda_k - 1 for interval T.
/// Returns how many were clamped. @pre ValidateEigenvalues passed.
int MapEigenvalues(const CVecX& s, double T_s, const EigenMapConfig& map, CVecX* gamma);

/// Real coefficients c_0..c_{n-1} of the monic polynomial prod_k (x - r_k).
VecX MonicFromRoots(const CVecX& roots);

/// Ackermann state feedback in complementary form for a single-input pair (Phi = I + N, b):
/// K = e_n^T [b, N b, ..., N^{n-1} b]^{-1} prod_k (N - gamma_k I), so eig(Phi - b K) =
/// 1 + gamma. Returns false (K untouched) if the pair is numerically uncontrollable.
bool PlaceStateFeedback(const MatX& N, const VecX& b, const CVecX& gamma, RowVecX* K);

/// Dual of PlaceStateFeedback for a single output row c: eig(Phi - L c) = 1 + gamma.
bool PlaceObserver(const MatX& N, const RowVecX& c, const CVecX& gamma, VecX* L);

/// Eigenvalues of a square matrix, for reports and tests (not the hot path).
CVecX Eigenvalues(const MatX& m);

}  // namespace aemc::control
