// Embedded model construction and validation.
#include "aemc/control/model.h"

#include <cmath>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

namespace {

std::string Shape(const Eigen::MatrixXd& m) {
  std::ostringstream os;
  os << m.rows() << "x" << m.cols();
  return os.str();
}

void CheckShape(const char* name, const Eigen::MatrixXd& m, Eigen::Index rows, Eigen::Index cols) {
  if (m.rows() != rows || m.cols() != cols) {
    std::ostringstream os;
    os << "model: " << name << " is " << Shape(m) << ", expected " << rows << "x" << cols;
    throw std::invalid_argument(os.str());
  }
  if (!m.allFinite()) {
    throw std::invalid_argument(std::string("model: ") + name + " has a non-finite entry");
  }
}

void CheckZeroBlock(const char* what, const Eigen::MatrixXd& block) {
  for (Eigen::Index i = 0; i < block.rows(); ++i) {
    for (Eigen::Index j = 0; j < block.cols(); ++j) {
      if (block(i, j) != 0.0) {
        std::ostringstream os;
        os << "model: " << what << " must be zero, entry (" << i << "," << j
           << ") = " << block(i, j);
        throw std::invalid_argument(os.str());
      }
    }
  }
}

EmbeddedModel MakeChain(double gain, const char* field) {
  if (!std::isfinite(gain) || gain <= 0.0) {
    std::ostringstream os;
    os << field << " = " << gain << ": must be finite and > 0";
    throw std::invalid_argument(os.str());
  }
  const double b = 1.0 / gain;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(3, 3);
  A(0, 1) = 1.0;
  A(1, 2) = b;
  Eigen::MatrixXd B = Eigen::MatrixXd::Zero(3, 1);
  B(1, 0) = b;
  Eigen::MatrixXd C = Eigen::MatrixXd::Zero(1, 3);
  C(0, 0) = 1.0;
  Eigen::MatrixXd G = Eigen::MatrixXd::Zero(3, 1);
  G(2, 0) = 1.0;
  EmbeddedModel m = EmbeddedModel::FromMatrices(A, B, C, G, C, 2);
  // x = S x_tilde with x_tilde = (p, T v, T^2 d / gain): T-free discrete matrices.
  m.scale_gain << 1.0, 1.0, gain;
  m.scale_order << 0, 1, 2;
  m.chain3 = true;
  return m;
}

}  // namespace

VecX EmbeddedModel::scaling(double T_s) const {
  VecX s(n());
  for (int i = 0; i < n(); ++i) {
    s(i) = scale_gain(i) / std::pow(T_s, scale_order(i));
  }
  return s;
}

EmbeddedModel EmbeddedModel::FromMatrices(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B,
                                          const Eigen::MatrixXd& C, const Eigen::MatrixXd& G,
                                          const Eigen::MatrixXd& F, int nc) {
  const Eigen::Index n = A.rows();
  if (n < 1 || n > kMaxStates - 1) {
    std::ostringstream os;
    os << "model: A has " << n << " states, allowed 1.." << kMaxStates - 1;
    throw std::invalid_argument(os.str());
  }
  if (nc < 1 || nc > n) {
    std::ostringstream os;
    os << "model: nc = " << nc << ", allowed 1.." << n;
    throw std::invalid_argument(os.str());
  }
  CheckShape("A", A, n, n);
  if (B.cols() < 1 || B.cols() > kMaxInputs) {
    throw std::invalid_argument("model: B has " + std::to_string(B.cols()) +
                                " inputs, allowed 1.." + std::to_string(kMaxInputs));
  }
  CheckShape("B", B, n, B.cols());
  if (C.rows() < 1 || C.rows() > kMaxOutputs) {
    throw std::invalid_argument("model: C has " + std::to_string(C.rows()) +
                                " outputs, allowed 1.." + std::to_string(kMaxOutputs));
  }
  CheckShape("C", C, C.rows(), n);
  if (G.cols() < 1 || G.cols() > kMaxStates) {
    throw std::invalid_argument("model: G has " + std::to_string(G.cols()) +
                                " noise inputs, allowed 1.." + std::to_string(kMaxStates));
  }
  CheckShape("G", G, n, G.cols());
  if (F.rows() < 1 || F.rows() > kMaxOutputs) {
    throw std::invalid_argument("model: F has " + std::to_string(F.rows()) +
                                " performance outputs, allowed 1.." + std::to_string(kMaxOutputs));
  }
  CheckShape("F", F, F.rows(), n);
  const Eigen::Index nd = n - nc;
  CheckZeroBlock("A_dc (disturbance rows, controllable columns of A)", A.bottomLeftCorner(nd, nc));
  CheckZeroBlock("B_d (disturbance rows of B)", B.bottomRows(nd));
  CheckZeroBlock("F_d (disturbance columns of F)", F.rightCols(nd));

  EmbeddedModel m;
  m.nc = nc;
  m.nd = static_cast<int>(nd);
  m.nu = static_cast<int>(B.cols());
  m.ny = static_cast<int>(C.rows());
  m.nw = static_cast<int>(G.cols());
  m.A = A;
  m.B = B;
  m.C = C;
  m.G = G;
  m.F = F;
  m.scale_gain = VecX::Ones(n);
  m.scale_order.setZero(n);
  Eigen::MatrixXd p = Eigen::MatrixXd::Identity(n, n);
  for (Eigen::Index k = 0; k < n; ++k) p = p * A;
  m.nilpotent = (p.array() == 0.0).all();
  return m;
}

EmbeddedModel MakeMassModel(double mass_kg) { return MakeChain(mass_kg, "mass_kg"); }

EmbeddedModel MakeRotaryModel(double inertia_kg_m2) {
  return MakeChain(inertia_kg_m2, "inertia_kg_m2");
}

const char* to_string(Status s) {
  switch (s) {
    case Status::kOk: return "ok";
    case Status::kNonFinite: return "non_finite";
    case Status::kWrongSize: return "wrong_size";
    case Status::kUnknownChannel: return "unknown_channel";
    case Status::kStampNotIncreasing: return "stamp_not_increasing";
    case Status::kIntervalTooLong: return "interval_too_long";
    case Status::kTooOld: return "too_old";
    case Status::kDuplicate: return "duplicate";
    case Status::kNotInitialized: return "not_initialized";
    case Status::kNoGains: return "no_gains";
  }
  return "unknown";
}

}  // namespace aemc::control
