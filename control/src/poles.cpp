// Eigenvalue mapping and single-channel Ackermann pole placement.
#include "aemc/control/poles.h"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

void ValidateEigenvalues(const ContinuousEigenvalues& s, int expected_count,
                         const EigenMapConfig& map, const char* field) {
  auto fail = [&](const std::string& why) {
    std::ostringstream os;
    os << field << ": " << why;
    throw std::invalid_argument(os.str());
  };
  if (static_cast<int>(s.size()) != expected_count) {
    fail("has " + std::to_string(s.size()) + " eigenvalues, expected " +
         std::to_string(expected_count));
  }
  if (map.kind == EigenMapping::kEulerComplementary &&
      !(std::isfinite(map.gamma_max) && map.gamma_max > 0.0)) {
    std::ostringstream os;
    os << "gamma_max = " << map.gamma_max << " must be finite and > 0";
    fail(os.str());
  }
  for (std::size_t i = 0; i < s.size(); ++i) {
    const auto v = s[i];
    std::ostringstream val;
    val << "[" << i << "] = " << v.real() << (v.imag() < 0 ? "" : "+") << v.imag() << "j";
    if (!std::isfinite(v.real()) || !std::isfinite(v.imag())) fail(val.str() + " is not finite");
    if (!(v.real() < 0.0)) fail(val.str() + " must have a negative real part");
    if (v.imag() != 0.0) {
      int pairs = 0;
      for (const auto& w : s) pairs += (w == std::conj(v)) ? 1 : 0;
      int same = 0;
      for (const auto& w : s) same += (w == v) ? 1 : 0;
      if (pairs != same) fail(val.str() + " has no matching complex conjugate");
    }
    if (map.kind == EigenMapping::kEulerComplementary) {
      const double zeta = -v.real() / std::abs(v);
      if (!(map.gamma_max < 2.0 * zeta)) {
        std::ostringstream os;
        os << val.str() << " has damping " << zeta << ": Euler clamp gamma_max = "
           << map.gamma_max << " must be < 2*damping = " << 2.0 * zeta;
        fail(os.str());
      }
    }
  }
}

int MapEigenvalues(const CVecX& s, double T_s, const EigenMapConfig& map, CVecX* gamma) {
  const Eigen::Index n = s.size();
  gamma->resize(n);
  int clamped = 0;
  for (Eigen::Index k = 0; k < n; ++k) {
    const std::complex<double> st = s(k) * T_s;
    if (map.kind == EigenMapping::kExact) {
      // expm1 of a complex argument without cancellation:
      // e^{a}(cos b + i sin b) - 1 = expm1(a) cos b - 2 sin^2(b/2) + i e^{a} sin b.
      const double a = st.real();
      const double b = st.imag();
      const double sh = std::sin(0.5 * b);
      (*gamma)(k) = {std::expm1(a) * std::cos(b) - 2.0 * sh * sh, std::exp(a) * std::sin(b)};
    } else {
      const double mag = std::abs(st);
      if (mag > map.gamma_max) {
        (*gamma)(k) = st * (map.gamma_max / mag);
        ++clamped;
      } else {
        (*gamma)(k) = st;
      }
    }
  }
  return clamped;
}

VecX MonicFromRoots(const CVecX& roots) {
  const Eigen::Index n = roots.size();
  // c holds coefficients of increasing degree, c(n) = 1.
  Eigen::Matrix<std::complex<double>, Eigen::Dynamic, 1, 0, kMaxStates + 1, 1> c(n + 1);
  c.setZero();
  c(0) = 1.0;
  for (Eigen::Index k = 0; k < n; ++k) {
    // multiply by (x - r_k)
    for (Eigen::Index j = k + 1; j > 0; --j) c(j) = c(j - 1) - roots(k) * c(j);
    c(0) = -roots(k) * c(0);
  }
  VecX out(n);
  for (Eigen::Index j = 0; j < n; ++j) out(j) = c(j).real();
  return out;
}

namespace {

// prod_k (N - gamma_k I) by Horner on the real coefficients.
MatX CharPolyOf(const MatX& N, const CVecX& gamma) {
  const Eigen::Index n = N.rows();
  const VecX c = MonicFromRoots(gamma);
  MatX p = MatX::Identity(n, n);
  for (Eigen::Index j = n - 1; j >= 0; --j) {
    p = p * N;
    p.diagonal().array() += c(j);
  }
  return p;
}

// Levels of a structural walk: R_k = A^k R_0 (one column per input or output), state i at
// the first k whose row i is non-zero; lead(i) the largest magnitude of that row. An entry
// counts as non-zero only above the round-off of the sums forming it (|A|^k |R_0|), so that a
// cancellation which should give zero does not make a state look reached early.
int Levels(const MatX& A, MatX R, TimeScaling* s, int sign) {
  const Eigen::Index n = A.rows();
  s->gain = VecX::Ones(n);
  s->power.setConstant(n, -1);
  MatX Rabs = R.cwiseAbs();
  const MatX Aabs = A.cwiseAbs();
  for (Eigen::Index k = 0; k < n; ++k) {
    for (Eigen::Index i = 0; i < n; ++i) {
      if (s->power(i) >= 0) continue;
      double lead = 0.0;
      for (Eigen::Index j = 0; j < R.cols(); ++j) {
        if (std::abs(R(i, j)) > 1e-12 * Rabs(i, j)) lead = std::max(lead, std::abs(R(i, j)));
      }
      if (lead > 0.0) {
        s->power(i) = static_cast<int>(k);
        // A power of two: S and S^-1 are then applied without rounding (as LAPACK's gebal).
        s->gain(i) = std::ldexp(1.0, sign * static_cast<int>(std::lround(std::log2(lead))));
      }
    }
    R = A * R;
    Rabs = Aabs * Rabs;
  }
  int unreached = -1;
  for (Eigen::Index i = n - 1; i >= 0; --i) {
    if (s->power(i) < 0) {
      s->power(i) = 0;
      unreached = static_cast<int>(i);
    } else {
      s->power(i) *= sign;
    }
  }
  return unreached;
}

}  // namespace

VecX TimeScaling::At(double T_s) const {
  VecX s(gain.size());
  for (Eigen::Index i = 0; i < gain.size(); ++i) s(i) = gain(i) * std::pow(T_s, power(i));
  return s;
}

int InputScaling(const MatX& A, const MatXU& B, TimeScaling* s) {
  return Levels(A, MatX(B), s, +1);
}

int OutputScaling(const MatX& A, const MatYX& C, TimeScaling* s) {
  return Levels(A.transpose(), MatX(C.transpose()), s, -1);
}

namespace {
// Factorises the controllability (Krylov) matrix W = [b, N b, ..., N^(n-1) b] into *lu and
// returns its pivot ratio as the conditioning measure (FullPivLU::rcond() allocates a heap
// matrix), 0 if W is singular.
double FactorKrylov(const MatX& N, const VecX& b, Eigen::FullPivLU<MatX>* lu) {
  const Eigen::Index n = N.rows();
  MatX W(n, n);
  VecX col = b;
  for (Eigen::Index j = 0; j < n; ++j) {
    W.col(j) = col;
    col = N * col;
  }
  lu->compute(W);
  return lu->isInvertible() ? lu->matrixLU().diagonal().cwiseAbs().minCoeff() / lu->maxPivot()
                            : 0.0;
}
}  // namespace

double PlacementPivotRatio(const MatX& N, const VecX& b) {
  Eigen::FullPivLU<MatX> lu(N.rows(), N.cols());
  return FactorKrylov(N, b, &lu);
}

bool PlaceStateFeedback(const MatX& N, const VecX& b, const CVecX& gamma, RowVecX* K) {
  const Eigen::Index n = N.rows();
  Eigen::FullPivLU<MatX> lu(n, n);
  if (!(FactorKrylov(N, b, &lu) > kMinPivotRatio)) return false;
  // e_n^T W^{-1}: solve W^T r = e_n.
  VecX en = VecX::Zero(n);
  en(n - 1) = 1.0;
  const VecX r = lu.transpose().solve(en);
  *K = r.transpose() * CharPolyOf(N, gamma);
  return true;
}

bool PlaceObserver(const MatX& N, const RowVecX& c, const CVecX& gamma, VecX* L) {
  RowVecX K;
  const MatX Nt = N.transpose();
  if (!PlaceStateFeedback(Nt, c.transpose(), gamma, &K)) return false;
  *L = K.transpose();
  return true;
}

CVecX Eigenvalues(const MatX& m) {
  Eigen::EigenSolver<MatX> es(m, false);
  return es.eigenvalues();
}

}  // namespace aemc::control
