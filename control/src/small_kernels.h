// Matrix-vector kernels for the per-measurement path at the small runtime orders used here
// (n <= kMaxStates): dispatched to fixed-size Eigen code, which is unrolled and never calls
// the general (blocked) kernel or memcpy/memset for a 3-vector.
#pragma once

#include "aemc/control/types.h"

namespace aemc::control::internal {

template <int N>
void MulVecN(const double* A, double* x) {
  using Vec = Eigen::Matrix<double, N, 1>;
  const Eigen::Map<const Eigen::Matrix<double, N, N>> a(A);
  Eigen::Map<Vec> v(x);
  const Vec r = a * v;
  v = r;
}

/// x = A x for an n x n A (n = A.rows() = x.size()).
inline void MulVec(const MatX& A, VecX* x) {
  double* d = x->data();
  switch (A.rows()) {
    case 1: MulVecN<1>(A.data(), d); return;
    case 2: MulVecN<2>(A.data(), d); return;
    case 3: MulVecN<3>(A.data(), d); return;
    case 4: MulVecN<4>(A.data(), d); return;
    case 5: MulVecN<5>(A.data(), d); return;
    case 6: MulVecN<6>(A.data(), d); return;
    case 7: MulVecN<7>(A.data(), d); return;
    default: MulVecN<kMaxStates>(A.data(), d); return;
  }
}

template <int N>
void InputPieceN(const double* Phi, const double* G, Eigen::Index nu, const double* u,
                 double* x) {
  using Vec = Eigen::Matrix<double, N, 1>;
  Eigen::Map<Vec> v(x);
  Vec r = Phi != nullptr ? Vec(Eigen::Map<const Eigen::Matrix<double, N, N>>(Phi) * v) : Vec(v);
  for (Eigen::Index j = 0; j < nu; ++j) r += Eigen::Map<const Vec>(G + j * N) * u[j];
  v = r;
}

/// One piece of the command response: x = Phi x + G u (ZOH), or x += G u when Phi is null
/// (Euler, eq. 3); G is n x nu, u holds nu values.
inline void InputPiece(const MatX* Phi, const MatXU& G, const double* u, VecX* x) {
  const double* p = Phi != nullptr ? Phi->data() : nullptr;
  const Eigen::Index nu = G.cols();
  double* d = x->data();
  switch (G.rows()) {
    case 1: InputPieceN<1>(p, G.data(), nu, u, d); return;
    case 2: InputPieceN<2>(p, G.data(), nu, u, d); return;
    case 3: InputPieceN<3>(p, G.data(), nu, u, d); return;
    case 4: InputPieceN<4>(p, G.data(), nu, u, d); return;
    case 5: InputPieceN<5>(p, G.data(), nu, u, d); return;
    case 6: InputPieceN<6>(p, G.data(), nu, u, d); return;
    case 7: InputPieceN<7>(p, G.data(), nu, u, d); return;
    default: InputPieceN<kMaxStates>(p, G.data(), nu, u, d); return;
  }
}

}  // namespace aemc::control::internal
