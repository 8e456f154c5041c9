// Eigenvalue mapping per interval and pole placement (Ackermann, complementary form; its
// multi-input generalisation by Luenberger's canonical form).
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

/// Diagonal state scaling x = S(T) x_tilde applied inside placement, S_ii = gain_i T^power_i,
/// for models that carry no analytic scaling of their own (the `matrices` ones). Chosen once
/// from the continuous pair; see InputScaling / OutputScaling. Why T-dependent rather than a
/// constant balancing (gebal/Osborne, Gramian or row norms): at short T the rows of the
/// discrete controllability/observability matrix spread as T^0..T^(n-1) (1e-42 at 1 us for
/// n = 8), which no T-independent diagonal removes; the power-of-two leading coefficients
/// then take out the units (m against mA), as a constant balancing would.
struct TimeScaling {
  VecX gain;                                                  ///< n, powers of two
  Eigen::Matrix<int, Eigen::Dynamic, 1, 0, kMaxStates, 1> power;  ///< n
  /// Diagonal of S(T). No heap allocation. @pre T_s > 0.
  VecX At(double T_s) const;
};

/// Scaling for state feedback on (A, B): state i first reached by the input through A^d_i
/// (d_i = min k with (A^k B)_i != 0, leading coefficient l_i) gets S_ii = 2^round(log2 l_i)
/// T^d_i. Since the discrete (N, Gamma) ~ (T A, T B) at short T, the scaled controllability
/// matrix S^-1 [Gamma, N Gamma, ...] then has O(T) leading entries in every row instead of rows
/// of order T^(1 + d_i) mixed with the states' units. Returns the first state never reached
/// (-1 if none; its S_ii is then 1).
int InputScaling(const MatX& A, const MatXU& B, TimeScaling* s);

/// Dual scaling for an observer on (A, C): state i first seen at the output through A^o_i
/// (o_i = min k with (C A^k)_i != 0, leading coefficient l_i) gets S_ii = 2^-round(log2 l_i)
/// T^-o_i. Returns the first state no row of C ever sees (-1 if none; its S_ii is then 1).
int OutputScaling(const MatX& A, const MatYX& C, TimeScaling* s);

/// Conditioning measure of the placement for (Phi = I + N, b): min/max pivot of the full-pivot
/// LU of [b, N b, ..., N^{n-1} b]. PlaceStateFeedback refuses at or below kMinPivotRatio.
double PlacementPivotRatio(const MatX& N, const VecX& b);
inline constexpr double kMinPivotRatio = 1e-13;

/// Ackermann state feedback in complementary form for a single-input pair (Phi = I + N, b):
/// K = e_n^T [b, N b, ..., N^{n-1} b]^{-1} prod_k (N - gamma_k I), so eig(Phi - b K) =
/// 1 + gamma. Returns false (K untouched) if the pair is numerically uncontrollable.
bool PlaceStateFeedback(const MatX& N, const VecX& b, const CVecX& gamma, RowVecX* K);

/// Multi-input state feedback for (Phi = I + N, Gamma), n x m, by Luenberger's controller
/// canonical form: the Krylov columns N^k Gamma_j are taken in the order k = 0, 1, ..., j =
/// 0..m-1 within each k, an input dropping out at its first column dependent on the ones taken
/// (relative residual <= kMultiInputRankTol), which gives the controllability indices mu_j
/// (sum n). With W the chosen columns grouped by input and q_i the last row of input i's block
/// of W^-1, z = T x with rows q_i N^k (k < mu_i) makes N a chain per input whose last rows
/// q_i N^mu_i are driven by the unit upper triangular B_m = [q_i N^(mu_i-1) Gamma]. The
/// requested gamma are dealt to the inputs' chains in the order given (mu_0 to input 0, ...);
/// a chain whose share would split a complex-conjugate pair is linked to the next one into a
/// single companion block. K solves B_m K = [q_i p_i(N)] (each group's polynomial) or the
/// linked rows, so eig(Phi - Gamma K) = 1 + gamma exactly (up to round-off), for any m. An
/// input with mu_j = 0 (its column dependent on earlier ones) gets a zero row of K. For m = 1
/// this is Ackermann and the call is PlaceStateFeedback itself (bit for bit). Returns false
/// (K untouched) if the pair is numerically uncontrollable (pivot ratio of W at or below
/// kMinPivotRatio). No heap allocation.
bool PlaceStateFeedbackMulti(const MatX& N, const MatXU& Gamma, const CVecX& gamma, MatUX* K);

/// PlacementPivotRatio for several inputs: the pivot ratio of the W PlaceStateFeedbackMulti
/// selects, 0 if fewer than n columns are independent. For one input, PlacementPivotRatio.
double PlacementPivotRatioMulti(const MatX& N, const MatXU& Gamma);
inline constexpr double kMultiInputRankTol = 1e-9;

/// Dual of PlaceStateFeedback for a single output row c: eig(Phi - L c) = 1 + gamma.
bool PlaceObserver(const MatX& N, const RowVecX& c, const CVecX& gamma, VecX* L);

/// Eigenvalues of a square matrix, for reports and tests (not the hot path).
CVecX Eigenvalues(const MatX& m);

}  // namespace aemc::control
