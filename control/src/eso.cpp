// Per-interval ESO gain design and propagation.
#include "aemc/control/eso.h"

#include "small_kernels.h"

#include <Eigen/LU>
#include <Eigen/QR>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

Eso::Eso(const EmbeddedModel& model, const EsoConfig& config) : model_(model), config_(config) {
  const int n = model.n();
  order_ = config.kind == EsoKind::kStatic ? n : n + 1;
  ValidateEigenvalues(config.eigenvalues_rad_s, order_, config.mapping, "eso.eigenvalues_rad_s");
  if (config.kind == EsoKind::kDynamic && !model.chain3) {
    throw std::invalid_argument(
        "eso.kind = dynamic: the dynamic noise-feedback ESO (eqs. 22-27) needs the 3-state "
        "(position, rate, disturbance) chain model");
  }
  s_.resize(order_);
  for (int k = 0; k < order_; ++k) s_(k) = config.eigenvalues_rad_s[static_cast<size_t>(k)];
  // A model without its own S(T) (FromMatrices leaves S = I) gets the structural output
  // scaling of each sensor row: placement in these coordinates stays well conditioned down
  // to T = 1 us, where unscaled the observability matrix spans T^0..T^(n-1) times the
  // states' units (poles.h, OutputScaling).
  own_scaling_ = (model.scale_order.array() == 0).all() && (model.scale_gain.array() == 1.0).all();
  if (own_scaling_) {
    for (int r = 0; r < model.ny; ++r) OutputScaling(model.A, model.C.row(r), &row_scaling_[r]);
  }
  TimeScaling all;
  const int unseen = OutputScaling(model.A, model.C, &all);
  if (unseen >= 0) {
    throw std::invalid_argument("eso: the model's (A, C) is not observable: state " +
                                std::to_string(unseen) +
                                " is seen by no row of C, directly or through A");
  }
  const double tc = config.gain_interval_max_s;
  if (!(std::isfinite(tc) && tc >= 0.0)) {
    std::ostringstream os;
    os << "eso.gain_interval_max_s = " << tc << ": must be finite and >= 0 (0 = off)";
    throw std::invalid_argument(os.str());
  }
  const double gap = config.gain_gap_min_s;
  // Without T_c (0, off) the gap minimum has no effect, so one knob turns the rule off.
  if (!(std::isfinite(gap) && gap >= 0.0 && (gap == 0.0 || tc == 0.0 || gap >= tc))) {
    std::ostringstream os;
    os << "eso.gain_gap_min_s = " << gap << ": must be 0 or >= eso.gain_interval_max_s = " << tc;
    throw std::invalid_argument(os.str());
  }
  if (config.channels.empty()) {
    for (int r = 0; r < model.ny; ++r) {
      ChannelDesign d;
      d.row = r;
      d.k = order_;
      d.s = s_;
      ch_.push_back(d);
    }
  } else {
    if (config.kind == EsoKind::kDynamic && config.channels.size() != 1) {
      throw std::invalid_argument("eso.kind = dynamic supports exactly one sensor channel");
    }
    DesignChannels();
  }
  if (config.kind == EsoKind::kDynamic) return;
  // The static ESO places with one row at a time: some channel must make the pair
  // numerically observable (the same test as the per-interval placement), and every channel
  // that sees only part of the state its own block.
  double best = 0.0;
  for (double T : {1e-5, 1e-3, 0.1}) {
    DiscreteModel dm;
    Discretize(model, T, config.discretization, &dm);
    for (int r = 0; r < model.ny; ++r) {
      const VecX S = ScalingAt(T, r);
      const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N * S.asDiagonal();
      const VecX ct = model.C.row(r).transpose().cwiseProduct(S);
      best = std::max(best, PlacementPivotRatio(Nt.transpose(), ct));
      if (own_scaling_) {  // ComputeGains' fallback
        best = std::max(best, PlacementPivotRatio(dm.N.transpose(), model.C.row(r).transpose()));
      }
    }
  }
  if (!(best > kMinPivotRatio)) {
    std::ostringstream os;
    os << "eso: the model's (A, C) is not observable from any single row of C (placement "
          "pivot ratio "
       << best << " at best, at T = 1e-5, 1e-3, 0.1 s)";
    throw std::invalid_argument(os.str());
  }
  for (std::size_t j = 0; j < ch_.size(); ++j) {
    const ChannelDesign& d = ch_[j];
    if (d.full) continue;
    double best_j = 0.0;
    for (double T : {1e-5, 1e-3, 0.1}) {
      DiscreteModel dm;
      Discretize(model, T, config.discretization, &dm);
      const MatX Nu = d.U.transpose() * dm.N * d.U;
      const VecX S = d.scaling.At(T);
      const MatX Nt = S.cwiseInverse().asDiagonal() * Nu * S.asDiagonal();
      if (d.rows > 1) {  // its rows together (rule 5)
        const MatYX cu = model.C.middleRows(d.row, d.rows) * d.U;
        best_j = std::max(best_j, PlacementPivotRatioMulti(
                                      Nt.transpose(), MatXU((cu * S.asDiagonal()).transpose())));
        best_j = std::max(best_j, PlacementPivotRatioMulti(Nu.transpose(), MatXU(cu.transpose())));
        continue;
      }
      const RowVecX cu = model.C.row(d.row) * d.U;
      best_j = std::max(best_j,
                        PlacementPivotRatio(Nt.transpose(), VecX(cu.transpose().cwiseProduct(S))));
      best_j = std::max(best_j, PlacementPivotRatio(Nu.transpose(), VecX(cu.transpose())));
    }
    if (!(best_j > kMinPivotRatio)) {
      std::ostringstream os;
      os << "eso: sensor channel " << j << " (row " << d.row
         << " of C): its block of the state is numerically unobservable from it (placement "
            "pivot ratio "
         << best_j << " at best)";
      throw std::invalid_argument(os.str());
    }
  }
}

namespace {

// Orthonormal basis of the unobservable subspace of (A, C): the kernel of the observability
// matrix [C; C A; ...; C A^(n-1)], rows normalised (units), rank decided at 1e-10 relative.
Eigen::MatrixXd Unobservable(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C) {
  const Eigen::Index n = A.rows(), q = C.rows();
  Eigen::MatrixXd O(n * q, n);
  Eigen::MatrixXd r = C;
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index k = 0; k < q; ++k) {
      const double m = r.row(k).cwiseAbs().maxCoeff();
      O.row(i * q + k) = m > 0.0 ? Eigen::RowVectorXd(r.row(k) / m) : Eigen::RowVectorXd(r.row(k));
    }
    r = r * A;
  }
  Eigen::FullPivLU<Eigen::MatrixXd> lu(O);
  lu.setThreshold(1e-10);
  if (lu.rank() == n) return Eigen::MatrixXd(n, 0);
  const Eigen::MatrixXd K = lu.kernel();
  const Eigen::HouseholderQR<Eigen::MatrixXd> qr(K);
  return Eigen::MatrixXd(qr.householderQ()).leftCols(K.cols());
}

// span(a) is contained in span(b) (b orthonormal).
bool Within(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  if (a.cols() == 0) return true;
  if (b.cols() == 0) return false;
  return (a - b * (b.transpose() * a)).cwiseAbs().maxCoeff() < 1e-8;
}

}  // namespace

void Eso::DesignChannels() {
  const int n = model_.n();
  const std::size_t nch = config_.channels.size();
  const Eigen::MatrixXd A = model_.A;
  if (config_.kind == EsoKind::kDynamic) {  // one channel (checked), the 3-state chain
    ChannelDesign d;
    d.row = config_.channels[0].row;
    if (d.row < 0 || d.row >= model_.ny) {
      throw std::invalid_argument("eso.channels[0].row = " + std::to_string(d.row) +
                                  ": allowed 0.." + std::to_string(model_.ny - 1));
    }
    if (config_.channels[0].rows != 1) {
      throw std::invalid_argument(
          "eso.channels[0].rows = " + std::to_string(config_.channels[0].rows) +
          ": the dynamic ESO takes a channel of one row");
    }
    d.k = order_;
    d.s = s_;
    ch_.push_back(d);
    return;
  }
  std::vector<Eigen::MatrixXd> unseen(nch);
  bool densities = true;
  for (std::size_t j = 0; j < nch; ++j) {
    const EsoChannel& c = config_.channels[j];
    const std::string f = "eso.channels[" + std::to_string(j) + "]";
    if (c.row < 0 || c.row >= model_.ny) {
      throw std::invalid_argument(f + ".row = " + std::to_string(c.row) + ": allowed 0.." +
                                  std::to_string(model_.ny - 1));
    }
    if (c.rows < 1 || c.rows > model_.ny - c.row) {
      throw std::invalid_argument(f + ".rows = " + std::to_string(c.rows) + ": allowed 1.." +
                                  std::to_string(model_.ny - c.row) + " (rows " +
                                  std::to_string(c.row) + ".. of C)");
    }
    if (!(std::isfinite(c.noise_density) && c.noise_density >= 0.0)) {
      std::ostringstream os;
      os << f << ".noise_density = " << c.noise_density << ": must be finite and >= 0";
      throw std::invalid_argument(os.str());
    }
    if (!(std::isfinite(c.rate_hz) && c.rate_hz >= 0.0)) {
      std::ostringstream os;
      os << f << ".rate_hz = " << c.rate_hz << ": must be finite and >= 0 (0: not given)";
      throw std::invalid_argument(os.str());
    }
    if ((c.rate_hz > 0.0) != (config_.channels[0].rate_hz > 0.0)) {
      std::ostringstream os;
      os << f << ".rate_hz = " << c.rate_hz
         << ": give every channel's rate or none (channel 0: " << config_.channels[0].rate_hz
         << ")";
      throw std::invalid_argument(os.str());
    }
    densities = densities && c.noise_density > 0.0;
    unseen[j] = Unobservable(A, Eigen::MatrixXd(model_.C.middleRows(c.row, c.rows)));
  }
  // Each channel's share of the fused steps: rate / sum of rates (equal without rates).
  double rate_sum = 0.0;
  for (const EsoChannel& c : config_.channels) rate_sum += c.rate_hz;
  // Channels in the order of their unobservable part, largest first (the ones that see the
  // fewest states); equal sizes must be the same subspace, and each must contain the next.
  std::vector<std::size_t> order(nch);
  for (std::size_t j = 0; j < nch; ++j) order[j] = j;
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return unseen[a].cols() > unseen[b].cols();
  });
  if (unseen[order.back()].cols() > 0 && config_.kind == EsoKind::kStatic) {
    throw std::invalid_argument(
        "eso: the sensor channels together do not observe the state: " +
        std::to_string(unseen[order.back()].cols()) +
        " direction(s) of it are seen by no channel, directly or through A (a rate sensor "
        "alone does not observe the position)");
  }
  ch_.resize(nch);
  Eigen::MatrixXd prev = Eigen::MatrixXd::Identity(n, n);  // basis of the part still unplaced
  int first = 0;
  for (std::size_t a = 0; a < nch;) {
    std::size_t b = a;
    const Eigen::MatrixXd& w = unseen[order[a]];
    while (b < nch && unseen[order[b]].cols() == w.cols()) {
      if (!Within(unseen[order[b]], w) || !Within(w, unseen[order[b]])) {
        throw std::invalid_argument("eso: sensor channels " + std::to_string(order[a]) + " and " +
                                    std::to_string(order[b]) +
                                    " see different parts of the state of the same size: not "
                                    "supported (one design needs nested parts)");
      }
      ++b;
    }
    if (!Within(w, prev)) {
      throw std::invalid_argument("eso: sensor channel " + std::to_string(order[a]) +
                                  " does not see what the channels seeing fewer states see: "
                                  "not supported (one design needs nested parts)");
    }
    const int k = static_cast<int>(prev.cols() - w.cols());
    // U: orthonormal complement of span(w) within span(prev).
    Eigen::MatrixXd U;
    if (w.cols() == 0) {
      U = prev;
    } else {
      const Eigen::MatrixXd m = prev.transpose() * w;
      const Eigen::HouseholderQR<Eigen::MatrixXd> qr(m);
      const Eigen::MatrixXd Q = qr.householderQ();
      U = prev * Q.rightCols(k);
    }
    ContinuousEigenvalues block(config_.eigenvalues_rad_s.begin() + first,
                                config_.eigenvalues_rad_s.begin() + first + k);
    std::string names;
    for (std::size_t i = a; i < b; ++i) names += (i > a ? ", " : "") + std::to_string(order[i]);
    ValidateEigenvalues(
        block, k, config_.mapping,
        ("eso.eigenvalues_rad_s[" + std::to_string(first) + ".." + std::to_string(first + k - 1) +
         "] (the block of sensor channel(s) " + names + ")")
            .c_str());
    double r_best = INFINITY;
    for (std::size_t i = a; i < b; ++i) {
      r_best = std::min(r_best, config_.channels[order[i]].noise_density);
    }
    // A channel of several rows places its block alone with its rows stacked (rule 5); it
    // must be alone in its group: beside another channel that sees the same part, their
    // alternation is not stable in general (each alone is; docs/config.md).
    for (std::size_t i = a; i < b && b - a > 1; ++i) {
      if (config_.channels[order[i]].rows > 1) {
        throw std::invalid_argument(
            "eso: sensor channel " + std::to_string(order[i]) + " has " +
            std::to_string(config_.channels[order[i]].rows) +
            " rows and sees the same part of "
            "the state as channel(s) " +
            names +
            ": a multi-row channel must be the only one that sees its part (not supported yet)");
      }
    }
    if (k == n && b - a > 1) {  // several channels see the whole state: rule 4, one design
      DesignFused(std::vector<std::size_t>(order.begin() + static_cast<std::ptrdiff_t>(a),
                                           order.begin() + static_cast<std::ptrdiff_t>(b)),
                  densities, rate_sum, block);
      first += k;
      prev = w;
      a = b;
      continue;
    }
    for (std::size_t i = a; i < b; ++i) {
      ChannelDesign& d = ch_[order[i]];
      d.row = config_.channels[order[i]].row;
      d.k = k;
      d.first = first;
      d.full = k == n;
      d.share = rate_sum > 0.0 ? config_.channels[order[i]].rate_hz / rate_sum
                               : 1.0 / static_cast<double>(nch);
      const double rho =
          densities ? std::pow(r_best / config_.channels[order[i]].noise_density, 0.5 / k) : 1.0;
      d.s.resize(k);
      for (int q = 0; q < k; ++q) d.s(q) = block[static_cast<std::size_t>(q)] * rho;
      d.rows = config_.channels[order[i]].rows;
      if (d.rows > kMaxInputs) {  // the placement's bound (the dual of several inputs)
        throw std::invalid_argument("eso: sensor channel " + std::to_string(order[i]) + " has " +
                                    std::to_string(d.rows) + " rows: at most " +
                                    std::to_string(kMaxInputs) + " per channel");
      }
      // Its rows (several: stacked, placed together by multi-output placement, rule 5).
      const MatYX rows_c = model_.C.middleRows(d.row, d.rows);
      if (!d.full) {
        d.U = U;
        const MatX Au = U.transpose() * A * U;
        const MatYX cu = rows_c * d.U;
        OutputScaling(Au, cu, &d.scaling);
      } else if (d.rows > 1) {
        if (own_scaling_) OutputScaling(model_.A, rows_c, &d.scaling);
        d.rows_eso = NestedRowsDesign(d);
      }
    }
    first += k;
    prev = w;
    a = b;
  }
}

std::shared_ptr<const Eso> Eso::NestedRowsDesign(const ChannelDesign& d) const {
  // The rows as one-row channels of their own design over the channel's eigenvalues: usable
  // when each row is a group of its own (strictly nested parts, rule 2), so that the rows'
  // gains applied together leave the error dynamics block triangular with every block's
  // eigenvalues (a row's gain lies in what the rows seeing less do not see).
  EsoConfig sub = config_;
  sub.channels.clear();
  sub.eigenvalues_rad_s.assign(d.s.data(), d.s.data() + d.s.size());
  for (int q = 0; q < d.rows; ++q) sub.channels.push_back(EsoChannel{d.row + q, 0.0, 0.0});
  std::shared_ptr<const Eso> e;
  try {
    e = std::make_shared<const Eso>(model_, sub);
  } catch (const std::invalid_argument&) {
    return nullptr;  // e.g. a conjugate pair split by the rows' blocks: stacked placement
  }
  int sum = 0;
  std::vector<bool> taken(static_cast<std::size_t>(model_.n()), false);
  for (int q = 0; q < d.rows; ++q) {
    const auto f = static_cast<std::size_t>(e->channel_first_eigenvalue(q));
    if (e->channel_block(q) < 1 || f >= taken.size() || taken[f]) return nullptr;  // shared
    taken[f] = true;
    sum += e->channel_block(q);
  }
  return sum == model_.n() && !e->channels_fused() ? e : nullptr;
}

void Eso::DesignFused(const std::vector<std::size_t>& members, bool densities, double rate_sum,
                      const ContinuousEigenvalues& block) {
  const int n = model_.n();
  const double nch = static_cast<double>(config_.channels.size());
  // Best noise first (ties: the order of the list): the best channel's row leads the stacked
  // pair, so its chain in the multi-output placement is the longest.
  std::vector<std::size_t> m = members;
  if (densities) {
    std::stable_sort(m.begin(), m.end(), [&](std::size_t x, std::size_t y) {
      return config_.channels[x].noise_density < config_.channels[y].noise_density;
    });
  } else {
    std::sort(m.begin(), m.end());
  }
  // Directions: a row parallel to an earlier one (c_j = kappa c_rep) measures the same output;
  // it shares that row's column, weighted by information kappa^2 / R.
  std::vector<double> kappa(m.size(), 1.0), info(m.size(), 1.0), info_sum;
  std::vector<int> dir(m.size(), -1);
  std::vector<Eigen::RowVectorXd> reps;
  for (std::size_t i = 0; i < m.size(); ++i) {
    const EsoChannel& c = config_.channels[m[i]];
    const Eigen::RowVectorXd row = model_.C.row(c.row);
    for (std::size_t r = 0; r < reps.size() && dir[i] < 0; ++r) {
      const double kap = row.dot(reps[r]) / reps[r].squaredNorm();
      if ((row - kap * reps[r]).norm() <= 1e-12 * row.norm()) {
        dir[i] = static_cast<int>(r);
        kappa[i] = kap;
      }
    }
    if (dir[i] < 0) {
      dir[i] = static_cast<int>(reps.size());
      reps.push_back(row);
      info_sum.push_back(0.0);
    }
    info[i] = densities ? kappa[i] * kappa[i] / c.noise_density : 1.0;
    info_sum[static_cast<std::size_t>(dir[i])] += info[i];
  }
  if (reps.size() > static_cast<std::size_t>(kMaxInputs)) {
    throw std::invalid_argument(
        "eso: " + std::to_string(reps.size()) +
        " sensor channels with different rows each see the whole state: the fused design "
        "supports at most " +
        std::to_string(kMaxInputs));
  }
  fused_C_.resize(static_cast<Eigen::Index>(reps.size()), n);
  for (std::size_t r = 0; r < reps.size(); ++r) {
    fused_C_.row(static_cast<Eigen::Index>(r)) = reps[r];
  }
  fused_rows_ = static_cast<int>(m.size());
  if (own_scaling_) OutputScaling(model_.A, fused_C_, &fused_scaling_);
  for (std::size_t i = 0; i < m.size(); ++i) {
    ChannelDesign& d = ch_[m[i]];
    const EsoChannel& c = config_.channels[m[i]];
    d.row = c.row;
    d.k = n;
    d.first = 0;
    d.full = true;
    d.share = rate_sum > 0.0 ? c.rate_hz / rate_sum : 1.0 / nch;
    d.fused = dir[i];
    // Averaged over the cycle, channel i injects share * weight * kappa * (its direction's
    // column, placed for T / share) c_rep: the information weights of a direction sum to 1,
    // so to first order in s T the average is the stacked placement's L c.
    d.weight = info[i] / info_sum[static_cast<std::size_t>(dir[i])] / kappa[i];
    d.s.resize(n);
    for (int q = 0; q < n; ++q) d.s(q) = block[static_cast<std::size_t>(q)];
  }
}

bool Eso::PlaceFused(const DiscreteModel& dm, double T_s, const ChannelDesign& d,
                     const CVecX& gamma, VecX* L) const {
  // One row of the stacked pair (Phi, C_f): its direction's column, times its weight.
  const VecX S = own_scaling_ ? fused_scaling_.At(T_s) : model_.scaling(T_s);
  MatXY Lf;
  if (!PlaceStacked(dm.N, S, fused_C_, gamma, own_scaling_, &Lf)) return false;
  *L = Lf.col(d.fused) * d.weight;
  return true;
}

bool Eso::PlaceStacked(const MatX& N, const VecX& S, const MatYX& Cs, const CVecX& gamma,
                       bool unscaled_fallback, MatXY* L) {
  // Stacked pair (N, C_s) in scaled coordinates x = S x_tilde: eig(N_t - L_t C_t) = gamma is
  // the state feedback problem (N_t', C_t') (PlaceStateFeedbackMulti, Luenberger's form);
  // L = S L_t, one column per row of C_s.
  const MatX Nt = S.cwiseInverse().asDiagonal() * N * S.asDiagonal();
  const MatXU Gt = (Cs * S.asDiagonal()).transpose();
  MatUX K;
  if (PlaceStateFeedbackMulti(Nt.transpose(), Gt, gamma, &K)) {
    *L = S.asDiagonal() * K.transpose();
    return true;
  }
  if (!unscaled_fallback) return false;
  const MatXU G = Cs.transpose();
  if (!PlaceStateFeedbackMulti(N.transpose(), G, gamma, &K)) return false;
  *L = K.transpose();
  return true;
}

bool Eso::channels_full() const {
  for (const ChannelDesign& d : ch_) {
    if (!d.full) return false;
  }
  return true;
}

VecX Eso::ScalingAt(double T_s, int row) const {
  return own_scaling_ ? row_scaling_[row].At(T_s) : model_.scaling(T_s);
}

void Eso::ComputeGains(double T_s, int channel, EsoGains* g) const {
  const double tc = config_.gain_interval_max_s;
  if (tc > 0.0 && T_s > tc && T_s > config_.gain_gap_min_s) {
    // Loss-aware: gains placed for the model over T (the gap) with the per-step eigenvalues
    // mapped at T_c, so the sample after lost ones is corrected like a regular sample instead
    // of being trusted for a (k+1)-period step; a frozen interval T > T_c keeps its requested
    // eigenvalues (inside the unit circle): the design certificate still holds.
    PlaceGainsWith(T_s, tc, channel, g);
    return;
  }
  PlaceGains(T_s, channel, g);
}

void Eso::PlaceGains(double T_s, int channel, EsoGains* g) const {
  PlaceGainsWith(T_s, T_s, channel, g);
}

void Eso::PlaceGainsWith(double T_s, double T_map, int channel, EsoGains* g) const {
  const int n = model_.n();
  const ChannelDesign& d = ch_[static_cast<std::size_t>(channel)];
  const int c_row = d.row;
  g->T_s = T_s;
  g->clamped = MapEigenvalues(d.s, T_map, config_.mapping, &g->gamma);
  g->Lp.setZero(n);
  g->L_more.resize(n, 0);
  g->beta = 0.0;
  if (config_.kind == EsoKind::kDynamic) {
    const VecX S = model_.scaling(T_s);
    // Characteristic polynomial of the error dynamics in gamma (normalised chain, x_tilde =
    // (p, T v, T^2 d / m)):  gamma^4 + beta gamma^3 + l0' gamma^2 + (beta l0' + l1 + m0) gamma
    // + beta l1 with l0' = l0 (Euler) or l0 + l1/2 (ZOH, from the T^2/2 term of Phi).
    // Matching prod (gamma - gamma_k) = gamma^4 + c3 gamma^3 + ... + c0 gives, in order:
    const VecX c = MonicFromRoots(g->gamma);
    const double beta = c(3);
    const double l1 = c(0) / beta;
    const double l0p = c(2);
    const double m0 = c(1) - beta * l0p - l1;
    const double l0 = config_.discretization == Discretization::kZoh ? l0p - 0.5 * l1 : l0p;
    g->beta = beta;
    g->L.setZero(n);
    g->L(1) = S(1) * l0;
    g->L(2) = S(2) * l1;
    g->Lp(1) = S(1) * m0;
    g->ok = beta > 0.0;
    return;
  }
  DiscreteModel dm;
  Discretize(model_, T_s, config_.discretization, &dm);
  if (d.rows > 1) {
    // A multi-row channel (rule 5): its rows stacked and placed together at T_i, on its block
    // (the whole state, or span(U) as below), each row taking its column. Before the one-row
    // block below: a multi-row channel that sees part of the state went there and kept only its
    // first row's gain, with no column for the others (an Eigen size assert under ASan).
    const MatYX Cs = model_.C.middleRows(c_row, d.rows);
    MatXY Ls;
    if (d.rows_eso) {
      // Nested rows: each row's gain of their rule-2 design, for this interval.
      g->clamped = 0;
      g->gamma.resize(d.k);
      Ls.resize(n, d.rows);
      g->ok = true;
      for (int q = 0; q < d.rows && g->ok; ++q) {
        EsoGains gq;
        d.rows_eso->PlaceGainsWith(T_s, T_map, q, &gq);
        g->ok = gq.ok;
        if (!g->ok) break;
        Ls.col(q) = gq.L;
        g->gamma.segment(d.rows_eso->channel_first_eigenvalue(q), gq.gamma.size()) = gq.gamma;
        g->clamped += gq.clamped;
      }
    } else if (d.full) {
      const VecX S = own_scaling_ ? d.scaling.At(T_s) : model_.scaling(T_s);
      g->ok = PlaceStacked(dm.N, S, Cs, g->gamma, own_scaling_, &Ls);
    } else {
      const MatX Nu = d.U.transpose() * dm.N * d.U;
      g->ok = PlaceStacked(Nu, d.scaling.At(T_s), MatYX(Cs * d.U), g->gamma, true, &Ls);
      if (g->ok) Ls = d.U * Ls;
    }
    if (g->ok) {
      g->L = Ls.col(0);
      g->L_more = Ls.rightCols(d.rows - 1);
    }
    return;
  }
  if (!d.full) {
    // The channel's block: the error dynamics on span(U) (the part of the state this channel
    // is the first to see, modulo what it does not see) is U' Phi U, block triangular with
    // the rest because both parts are A-invariant; L = U L_u leaves the blocks of the
    // channels seeing fewer states untouched.
    const MatX Nu = d.U.transpose() * dm.N * d.U;
    const RowVecX cu = model_.C.row(c_row) * d.U;
    const VecX S = d.scaling.At(T_s);
    const MatX Nt = S.cwiseInverse().asDiagonal() * Nu * S.asDiagonal();
    const RowVecX ct = cu.cwiseProduct(S.transpose());
    VecX Lt;
    g->ok = PlaceObserver(Nt, ct, g->gamma, &Lt);
    if (g->ok) {
      g->L = d.U * S.cwiseProduct(Lt);
    } else {
      g->ok = PlaceObserver(Nu, cu, g->gamma, &Lt);
      if (g->ok) g->L = d.U * Lt;
    }
    return;
  }
  if (d.fused >= 0) {
    // Placed for T_i / w: over a cycle the channel is measured a fraction w of the steps, so
    // it corrects for 1 / w intervals (to first order in s T the stacked placement's column
    // divided by w; unlike that, bounded at long intervals: docs/config.md, rule 4).
    const double Tw = T_s / d.share;
    g->clamped = MapEigenvalues(d.s, T_map / d.share, config_.mapping, &g->gamma);
    DiscreteModel dw;
    Discretize(model_, Tw, config_.discretization, &dw);
    VecX L;
    g->ok = PlaceFused(dw, Tw, d, g->gamma, &L);
    if (g->ok) g->L = L;
    return;
  }
  // Place in scaled coordinates x = S x_tilde, where the pair is well conditioned; L = S L_t.
  const VecX S = ScalingAt(T_s, c_row);
  const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N * S.asDiagonal();
  const RowVecX ct = model_.C.row(c_row).cwiseProduct(S.transpose());
  VecX Lt;
  g->ok = PlaceObserver(Nt, ct, g->gamma, &Lt);
  if (g->ok) {
    g->L = S.cwiseProduct(Lt);
  } else if (own_scaling_) {
    // S(T) ~ T^-o_i is right for short intervals; at long ones a fast stable mode saturates
    // and the unscaled pair may be the better conditioned: never refuse what S = I places.
    g->ok = PlaceObserver(dm.N, model_.C.row(c_row), g->gamma, &Lt);
    if (g->ok) g->L = Lt;
  }
}

void Eso::Propagate(const DiscreteModel& dm, const EsoGains& g, const VecX& du,
                    EsoState* s) const {
  internal::MulVec(dm.Phi, &s->x);
  s->x += du + g.L * s->e + g.Lp * s->p;
  // A multi-row channel's further rows (no columns for a one-row channel).
  for (Eigen::Index q = 0; q < g.L_more.cols(); ++q) s->x += g.L_more.col(q) * s->e_more[q];
  if (config_.kind == EsoKind::kDynamic) s->p = (1.0 - g.beta) * s->p + s->e;
}

bool Eso::Filter(const DiscreteModel& dm, const EsoGains& g, const EsoState& s,
                 VecX* x) const {
  const int n = model_.n();
  VecX z = g.L * s.e;
  if (config_.kind == EsoKind::kDynamic) z += g.Lp * s.p;
  for (Eigen::Index q = 0; q < g.L_more.cols(); ++q) z += g.L_more.col(q) * s.e_more[q];
  VecX w(n);
  bool upper = true;
  for (int j = 0; j < n - 1 && upper; ++j) {
    for (int i = j + 1; i < n; ++i) upper = upper && dm.Phi(i, j) == 0.0;
  }
  if (upper) {
    // Upper triangular (every integrator chain, ZOH and Euler: unit diagonal): back
    // substitution, backward stable without scaling or pivoting.
    for (int i = n - 1; i >= 0; --i) {
      const double d = dm.Phi(i, i);
      double r = z(i), row_max = std::abs(d);
      for (int j = i + 1; j < n; ++j) {
        r -= dm.Phi(i, j) * w(j);
        row_max = std::max(row_max, std::abs(dm.Phi(i, j)));
      }
      if (!(std::abs(d) > 1e-12 * row_max)) return false;
      w(i) = r / d;
    }
  } else {
    // General Phi: solve Phi_tilde w_tilde = z_tilde in x = S x_tilde, Phi_tilde = S^-1 Phi S.
    const VecX S = model_.scaling(g.T_s);
    const MatX Pt = S.cwiseInverse().asDiagonal() * dm.Phi * S.asDiagonal();
    const Eigen::FullPivLU<MatX> lu(Pt);
    const double big = lu.maxPivot();
    const double small = lu.matrixLU().diagonal().cwiseAbs().minCoeff();
    if (!(big > 0.0) || !(small > 1e-12 * big)) return false;
    w = S.cwiseProduct(VecX(lu.solve(VecX(z.cwiseQuotient(S)))));
  }
  if (!w.allFinite()) return false;
  *x = s.x + w;
  return true;
}

MatX Eso::ErrorMatrix(const DiscreteModel& dm, const EsoGains& g, int channel) const {
  const int n = model_.n();
  const int c_row = channel_row(channel);
  MatX m = MatX::Zero(order_, order_);
  m.topLeftCorner(n, n) = dm.Phi - g.L * model_.C.row(c_row);
  for (Eigen::Index q = 0; q < g.L_more.cols(); ++q) {
    m.topLeftCorner(n, n) -= g.L_more.col(q) * model_.C.row(c_row + 1 + static_cast<int>(q));
  }
  if (config_.kind == EsoKind::kDynamic) {
    // error eps = x - x_hat, e = c eps: eps+ = (Phi - L c) eps - Lp p; p+ = c eps + (1-beta) p
    m.topRightCorner(n, 1) = -g.Lp;
    m.bottomLeftCorner(1, n) = model_.C.row(c_row);
    m(n, n) = 1.0 - g.beta;
  }
  return m;
}

}  // namespace aemc::control
