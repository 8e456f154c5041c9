// Eigenvalue mapping, single-channel Ackermann pole placement and its multi-input form.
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

namespace {
// Controllability indices and the Krylov columns of Luenberger's canonical form (poles.h).
struct KrylovSelection {
  int blocks = 0;              // inputs with mu > 0
  int input[kMaxInputs] = {};  // input of block i
  int mu[kMaxInputs] = {};     // its controllability index
  MatX W;                      // [G_i, N G_i, ..., N^(mu_i-1) G_i] for each block in turn
};

// Columns N^k G_j in the order k, then j; an input drops out at its first column whose
// residual against the span of those taken (Gram-Schmidt, twice) is <= kMultiInputRankTol of
// its norm. False if fewer than n columns are taken.
bool SelectKrylov(const MatX& N, const MatXU& G, KrylovSelection* s) {
  const int n = static_cast<int>(N.rows()), m = static_cast<int>(G.cols());
  MatX basis(n, n);
  MatXU cur = G;
  bool active[kMaxInputs] = {};
  int mu[kMaxInputs] = {};
  for (int j = 0; j < m; ++j) active[j] = true;
  int taken = 0;
  for (int k = 0; k < n && taken < n; ++k) {
    for (int j = 0; j < m && taken < n; ++j) {
      if (!active[j]) continue;
      const double norm = cur.col(j).norm();
      VecX r = cur.col(j);
      for (int pass = 0; pass < 2; ++pass) {
        for (int t = 0; t < taken; ++t) r -= basis.col(t).dot(r) * basis.col(t);
      }
      const double rn = r.norm();
      if (!(norm > 0.0 && std::isfinite(norm)) || !(rn > kMultiInputRankTol * norm)) {
        active[j] = false;
        continue;
      }
      basis.col(taken) = r / rn;
      ++taken;
      ++mu[j];
    }
    cur = N * cur;
  }
  if (taken < n) return false;
  s->W.resize(n, n);
  s->blocks = 0;
  int col = 0;
  for (int j = 0; j < m; ++j) {
    if (mu[j] == 0) continue;
    s->input[s->blocks] = j;
    s->mu[s->blocks] = mu[j];
    ++s->blocks;
    VecX c = G.col(j);
    for (int k = 0; k < mu[j]; ++k) {
      s->W.col(col++) = c;
      c = N * c;
    }
  }
  return true;
}

double PivotRatio(const Eigen::FullPivLU<MatX>& lu) {
  return lu.isInvertible() ? lu.matrixLU().diagonal().cwiseAbs().minCoeff() / lu.maxPivot() : 0.0;
}

// gamma[a, a + len) holds each complex value as often as its conjugate.
bool ConjugateClosed(const CVecX& g, Eigen::Index a, Eigen::Index len) {
  for (Eigen::Index i = a; i < a + len; ++i) {
    if (g(i).imag() == 0.0) continue;
    int same = 0, conj = 0;
    for (Eigen::Index j = a; j < a + len; ++j) {
      same += g(j) == g(i) ? 1 : 0;
      conj += g(j) == std::conj(g(i)) ? 1 : 0;
    }
    if (same != conj) return false;
  }
  return true;
}
}  // namespace

double PlacementPivotRatioMulti(const MatX& N, const MatXU& Gamma) {
  if (Gamma.cols() == 1) return PlacementPivotRatio(N, Gamma.col(0));
  KrylovSelection sel;
  if (!SelectKrylov(N, Gamma, &sel)) return 0.0;
  Eigen::FullPivLU<MatX> lu(N.rows(), N.cols());
  lu.compute(sel.W);
  return PivotRatio(lu);
}

bool PlaceStateFeedbackMulti(const MatX& N, const MatXU& Gamma, const CVecX& gamma, MatUX* K) {
  const Eigen::Index n = N.rows();
  if (Gamma.cols() == 1) {
    RowVecX k1;
    if (!PlaceStateFeedback(N, Gamma.col(0), gamma, &k1)) return false;
    K->resize(1, n);
    K->row(0) = k1;
    return true;
  }
  KrylovSelection sel;
  if (!SelectKrylov(N, Gamma, &sel)) return false;
  Eigen::FullPivLU<MatX> lu(n, n);
  lu.compute(sel.W);
  if (!(PivotRatio(lu) > kMinPivotRatio)) return false;
  const int b = sel.blocks;
  // q_i = e_sigma_i^T W^-1 (sigma_i the last column of block i), the rows of T and q_i N^mu_i.
  MatUX q(b, n), qN(b, n);
  MatX T(n, n);
  int sigma = -1, row = 0;
  for (int i = 0; i < b; ++i) {
    sigma += sel.mu[i];
    VecX e = VecX::Zero(n);
    e(sigma) = 1.0;
    const VecX qi = lu.transpose().solve(e);
    RowVecX r = qi.transpose();
    q.row(i) = r;
    for (int k = 0; k < sel.mu[i]; ++k) {
      T.row(row++) = r;
      r = r * N;
    }
    qN.row(i) = r;
  }
  // B_m(i, l) = q_i N^(mu_i-1) Gamma_input(l), unit upper triangular in exact arithmetic.
  MatUU Bm(b, b);
  row = -1;
  for (int i = 0; i < b; ++i) {
    row += sel.mu[i];
    for (int l = 0; l < b; ++l) Bm(i, l) = T.row(row).dot(Gamma.col(sel.input[l]));
  }
  // Target rows: blocks first..i form one companion group over gamma[ev, ev + d).
  MatUX R(b, n);
  Eigen::Index ev = 0;
  int first = 0, group_row = 0, d = 0;
  for (int i = 0; i < b; ++i) {
    d += sel.mu[i];
    if (i + 1 < b && !ConjugateClosed(gamma, ev, d)) continue;
    const VecX c = MonicFromRoots(gamma.segment(ev, d));
    for (int l = first; l < i; ++l) R.row(l) = qN.row(l) - q.row(l + 1);
    RowVecX last = qN.row(i);
    for (int j = 0; j < d; ++j) last += c(j) * T.row(group_row + j);
    R.row(i) = last;
    ev += d;
    group_row += d;
    first = i + 1;
    d = 0;
  }
  Eigen::FullPivLU<MatUU> blu(b, b);
  blu.compute(Bm);
  if (!blu.isInvertible()) return false;
  const MatUX Ka = blu.solve(R);
  if (!Ka.allFinite()) return false;
  K->setZero(Gamma.cols(), n);
  for (int l = 0; l < b; ++l) K->row(sel.input[l]) = Ka.row(l);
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
