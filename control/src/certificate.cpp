// Design certificate: frozen-interval closed loop of the real system over a log grid of T.
//
// The loop, at a frozen interval T with the command applied at the measurement stamp:
//
// * Real plant: the exact ZOH discretisation of the embedded model's controllable part
//   (A_c, B_c), driven by u, with the disturbance zero. The disturbance states are the
//   observer's model of an unknown input, not part of the plant: the full model with its
//   disturbance dynamics would add the exogenous signal's own modes (lambda = 1 for the
//   constant disturbance of eqs. 19-20), which no feedback can move and which say nothing about
//   stability of the loop. A disturbance enters the linear loop as an external input, so if
//   the loop without it is stable, its response to any bounded disturbance is bounded.
//   Because A is block upper triangular, exp(A T)'s top-left block is exp(A_c T), so the
//   plant is the top-left (nc x nc) block of the model's exact ZOH.
// * ESO, as ControllerUnit::Step runs it (predictor form, eqs. 22-25): the estimate xh_k at
//   stamp k is a priori (it has not seen y_k); e_k = y_k - c xh_k; over the next interval
//     xh_{k+1} = Phi_e xh_k + Gamma_e u_k + L e_k + Lp p_k,  p_{k+1} = (1 - beta) p_k + e_k
//   with (Phi_e, Gamma_e) the configured discretisation (Euler or ZOH) and the gains
//   computed for T exactly as the unit computes them (Eso::ComputeGains); p only for the
//   dynamic ESO.
// * Command, as ControllerUnit::CommandAt runs it with hold_s = T (the newest interval, what
//   the server and the simulator pass on measurement-driven execution): K(T) from
//   ControlLaw::ComputeGains, u_k = -K (xh_c + Q xh_d) - M xh_d (reference zero, no
//   saturation: the certificate is about the linear loop). The unit predicts the estimate to
//   the apply time (predict_to_apply); with a frozen interval and zero delay the apply time
//   is the stamp, where the prediction is the estimate itself, so the command uses xh_k, or
//   with estimate_for_command = filtered (the default) the a posteriori estimate
//   xh_k + M e_k + Mp p_k, Phi_e (M, Mp) = (L, Lp), which Eso::Filter computes (the unit
//   falls back to xh_k where Phi_e is singular, and so does the certificate).
//   A command delay (apply margin, link delay) or periodic execution is not modelled.
//
// The joint state z = (x_c, xh, p) then evolves as z_{k+1} = (I + N_cl) z_k with
//   N_cl = [[N_c,     -G_c Kx,                   0    ],
//           [L c_c,   N_e - G_e Kx - L c,        Lp   ],
//           [c_c,     -c,                       -beta ]]
// where N = Phi - I (computed without cancellation), Kx = [K, K Q + M] and c_c the
// controllable part of the measured row. It is built in the similar (x_c, estimation error, p)
// coordinates (see Analyze), where separation shows as a zero block. The eigenvalues are
// computed on N_cl, balanced by a diagonal similarity, because near T -> 0 every lambda
// clusters at 1 while gamma = lambda - 1 stays resolvable to relative precision; the radius
// is then |1 + gamma| and the margin 1 - |lambda| = -(2 Re gamma + |gamma|^2) / (1 + |lambda|).
#include "aemc/control/certificate.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <stdexcept>
#include <utility>

namespace aemc::control {

namespace {

// Parlett-Reinsch balancing (as LAPACK's dgebal without permutations): a diagonal similarity
// by powers of two, so exact, that makes row and column norms comparable. The eigen-solver's
// error is relative to the norm of the balanced matrix.
void Balance(Eigen::MatrixXd* a) {
  const Eigen::Index n = a->rows();
  constexpr double kRadix = 2.0, kSq = kRadix * kRadix;
  bool done = false;
  for (int iter = 0; !done && iter < 200; ++iter) {
    done = true;
    for (Eigen::Index i = 0; i < n; ++i) {
      double c = 0.0, r = 0.0;
      for (Eigen::Index j = 0; j < n; ++j) {
        if (j == i) continue;
        c += std::abs((*a)(j, i));
        r += std::abs((*a)(i, j));
      }
      if (c == 0.0 || r == 0.0) continue;
      const double s = c + r;
      double f = 1.0, g = r / kRadix;
      while (c < g) {
        f *= kRadix;
        c *= kSq;
      }
      g = r * kRadix;
      while (c > g) {
        f /= kRadix;
        c /= kSq;
      }
      if ((c + r) / f < 0.95 * s) {
        done = false;
        a->row(i) /= f;
        a->col(i) *= f;
      }
    }
  }
}

double SlowestRate(const ControllerConfig& c) {
  double s = INFINITY;
  for (const auto& v : c.eso.eigenvalues_rad_s) s = std::min(s, std::abs(v));
  for (const auto& v : c.law.eigenvalues_rad_s) s = std::min(s, std::abs(v));
  return s;
}

std::string Num(const char* fmt, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, v);
  return buf;
}

// T with enough digits that a grid point near a decade reads as one.
std::string Seconds(double T) { return Num(T >= 1e-3 ? "%.4g" : "%.3g", T); }

// The joint matrix N_cl (see the top of the file) of one interval T measured by sensor
// channel `ch`; false if the gains cannot be placed (or N_cl is not finite).
bool LoopMatrix(const ControllerConfig& config, const Eso& eso, const ControlLaw& law, double T,
                int ch, Eigen::MatrixXd* out) {
  const EmbeddedModel& m = config.model;
  const int nc = m.nc, n = m.n(), o = eso.order();
  EsoGains eg;
  eso.ComputeGains(T, ch, &eg);
  ControlGains kg;
  law.ComputeGains(T, &kg);
  if (!(eg.ok && kg.ok)) return false;
  // A gain column per row of the channel, or nothing to certify.
  if (eg.L_more.cols() != eso.channel_rows(ch) - 1) return false;

  DiscreteModel plant, obs;
  Discretize(m, T, Discretization::kZoh, &plant);
  Discretize(m, T, config.eso.discretization, &obs);
  // u = -Kx xh (nu x n; one row per input).
  const int nu = m.nu;
  const Eigen::MatrixXd K = kg.K;
  Eigen::MatrixXd Kx(nu, n);
  Kx.leftCols(nc) = K;
  if (m.nd > 0) {
    Kx.rightCols(m.nd) =
        K * Eigen::MatrixXd(law.rejection().Q) + Eigen::MatrixXd(law.rejection().M);
  }
  // The channel's rows of C (one, or several for a multi-row channel) and their gains.
  const int rows = eso.channel_rows(ch);
  const Eigen::MatrixXd c = m.C.middleRows(eso.channel_row(ch), rows);
  const Eigen::MatrixXd Gc = plant.Gamma.topRows(nc);
  const Eigen::MatrixXd Ge = obs.Gamma;
  Eigen::MatrixXd L(n, rows);
  L.col(0) = eg.L;
  if (rows > 1) L.rightCols(rows - 1) = eg.L_more;
  // In (x_c, eps = E x_c - xh, p) coordinates, E = [I; 0] (a similarity of (x_c, xh, p)):
  //   x+   = (Phi_c - G_c K) x + G_c Kx eps
  //   eps+ = [E N_c - N_e E - (E G_c - G_e) K] x + [N_e + I - L c + (E G_c - G_e) Kx] eps
  //          - Lp p
  //   p+   = c eps + (1 - beta) p
  // For a ZOH observer the x -> eps block is exactly zero (the same discretisation computed
  // twice), the loop is block triangular (separation), and each block's eigenvalues are
  // computed alone: a joint cluster near 0 or 1 is more sensitive than either block's.
  // The command's dependence on (eps, p): u = -K x + Ku_eps eps + Ku_p p. Predictor form:
  // Ku_eps = Kx, Ku_p = 0. Filtered: e = c eps, so u = -Kx (xh + M c eps + Mp p) gives
  // Ku_eps = Kx (I - M c), Ku_p = -Kx Mp.
  Eigen::MatrixXd Ku_eps = Kx;
  Eigen::VectorXd Ku_p = Eigen::VectorXd::Zero(nu);
  if (config.estimate_for_command == CommandEstimate::kFiltered) {
    // M column q: the filter of a unit innovation in the channel's row q.
    EsoState unit_p;
    unit_p.x = VecX::Zero(n);
    unit_p.p = o > n ? 1.0 : 0.0;
    Eigen::MatrixXd M(n, rows);
    bool ok = true;
    for (int q = 0; q < rows && ok; ++q) {
      EsoState unit_e;
      unit_e.x = VecX::Zero(n);
      (q == 0 ? unit_e.e : unit_e.e_more[q - 1]) = 1.0;
      VecX Mq;
      ok = eso.Filter(obs, eg, unit_e, &Mq);
      if (ok) M.col(q) = Mq;
    }
    VecX Mp;
    if (ok && eso.Filter(obs, eg, unit_p, &Mp)) {
      Ku_eps = Kx - (Kx * M) * c;
      Ku_p = -(Kx * Eigen::VectorXd(Mp));
    }
  }
  const int dim = nc + o;
  Eigen::MatrixXd E = Eigen::MatrixXd::Zero(n, nc);
  E.topRows(nc).setIdentity();
  const Eigen::MatrixXd dG = E * Gc - Ge;
  Eigen::MatrixXd N = Eigen::MatrixXd::Zero(dim, dim);
  const Eigen::MatrixXd Nc = plant.N.topLeftCorner(nc, nc);
  const Eigen::MatrixXd Ne = obs.N;
  N.topLeftCorner(nc, nc) = Nc - Gc * K;
  N.block(0, nc, nc, n) = Gc * Ku_eps;
  N.block(nc, 0, n, nc) = E * Nc - Ne * E - dG * K;
  N.block(nc, nc, n, n) = Ne - L * c + dG * Ku_eps;
  if (o > n) {
    N.block(0, nc + n, nc, 1) = Gc * Ku_p;
    N.block(nc, nc + n, n, 1) = -Eigen::VectorXd(eg.Lp) + dG * Ku_p;
    N.block(nc + n, nc, 1, n) = c;
    N(nc + n, nc + n) = -eg.beta;
  }
  if (!N.allFinite()) return false;
  *out = std::move(N);
  return true;
}

FrozenLoop Analyze(const ControllerConfig& config, const Eso& eso, const ControlLaw& law, double T,
                   int ch) {
  const int nc = config.model.nc, o = eso.order();
  FrozenLoop r;
  r.T_s = T;
  r.channel = ch;
  Eigen::MatrixXd N;
  r.placed = LoopMatrix(config, eso, law, T, ch, &N);
  if (!r.placed) return r;
  const int dim = nc + o;
  const bool triangular = N.block(nc, 0, o, nc).cwiseAbs().maxCoeff() == 0.0;
  auto eig = [](Eigen::MatrixXd a, bool* ok) {
    Balance(&a);
    const Eigen::EigenSolver<Eigen::MatrixXd> es(a, false);
    *ok = es.info() == Eigen::Success;
    return Eigen::VectorXcd(es.eigenvalues());
  };
  bool ok1 = true, ok2 = true;
  r.gamma.resize(dim);
  if (triangular) {
    r.gamma.head(nc) = eig(N.topLeftCorner(nc, nc), &ok1);
    r.gamma.tail(o) = eig(N.bottomRightCorner(o, o), &ok2);
  } else {
    r.gamma = eig(N, &ok1);
  }
  if (!ok1 || !ok2) {
    r.placed = false;
    return r;
  }
  r.eigenvalues = r.gamma;
  r.eigenvalues.array() += 1.0;
  r.margin = INFINITY;
  for (Eigen::Index k = 0; k < r.gamma.size(); ++k) {
    const std::complex<double> g = r.gamma(k);
    const double mod = std::abs(1.0 + g);
    const double margin = -(2.0 * g.real() + std::norm(g)) / (1.0 + mod);
    if (margin < r.margin) {
      r.margin = margin;
      r.radius = mod;
    }
  }
  r.stable = r.margin > kCertificateMarginRel * SlowestRate(config) * T;
  return r;
}

// The nominal fusion cycle: (channel, interval after its measurement) in stamp order over the
// hyperperiod of the channels' nominal rates (periods rounded to 1 us), channel j's stamps
// offset by j g / m (g the periods' gcd, m channels) so that no two coincide; intervals
// relative to their mean (mean 1). Without rates, or a hyperperiod of more than 256 samples:
// every channel once in turn at equal intervals.
std::vector<std::pair<int, double>> NominalCycle(const Eso& eso) {
  const std::vector<EsoChannel>& chs = eso.config().channels;
  const int m = eso.channels();
  std::vector<std::pair<int, double>> cycle;
  std::vector<long long> period;
  long long g = 0, h = 1;
  bool rates = !chs.empty() && static_cast<int>(chs.size()) == m;
  for (int j = 0; rates && j < m; ++j) {
    const double f = chs[static_cast<std::size_t>(j)].rate_hz;
    rates = f > 0.0;
    if (!rates) break;
    period.push_back(std::max<long long>(1, std::llround(1e6 / f)));
    g = std::gcd(g, period.back());
    h = std::lcm(h, period.back());
    rates = h > 0 && h <= 256LL * period.back();
  }
  if (rates) {
    long long samples = 0;
    for (const long long p : period) samples += h / p;
    rates = samples <= 256;
  }
  if (!rates) {
    for (int j = 0; j < m; ++j) cycle.emplace_back(j, 1.0);
    return cycle;
  }
  std::vector<std::pair<double, int>> stamps;
  for (int j = 0; j < m; ++j) {
    const double offset = static_cast<double>(g) * j / m;
    for (long long t = 0; t < h; t += period[static_cast<std::size_t>(j)]) {
      stamps.emplace_back(static_cast<double>(t) + offset, j);
    }
  }
  std::sort(stamps.begin(), stamps.end());
  const double mean = static_cast<double>(h) / static_cast<double>(stamps.size());
  for (std::size_t i = 0; i < stamps.size(); ++i) {
    const double next =
        i + 1 < stamps.size() ? stamps[i + 1].first : stamps[0].first + static_cast<double>(h);
    cycle.emplace_back(stamps[i].second, (next - stamps[i].first) / mean);
  }
  return cycle;
}

// Channels that see only part of the state do not make a stable loop alone (what they do not
// see keeps its open-loop modes), nor do several channels that see the whole state with the
// fused design (each one's gain is its share of a stacked placement): the loop is certified
// over the nominal fusion cycle (NominalCycle), its intervals scaled to mean T. Radius and
// margin per step (the cycle's radius to the power 1 / steps); no gamma form here, the
// product is formed in lambda.
FrozenLoop AnalyzeCycle(const ControllerConfig& config, const Eso& eso, const ControlLaw& law,
                        double T) {
  FrozenLoop r;
  r.T_s = T;
  r.channel = -1;
  Eigen::MatrixXd P;
  const std::vector<std::pair<int, double>> cycle = NominalCycle(eso);
  for (std::size_t i = 0; i < cycle.size(); ++i) {
    Eigen::MatrixXd N;
    if (!LoopMatrix(config, eso, law, T * cycle[i].second, cycle[i].first, &N)) return r;
    N += Eigen::MatrixXd::Identity(N.rows(), N.cols());
    P = i == 0 ? N : Eigen::MatrixXd(N * P);
  }
  r.placed = true;
  Balance(&P);
  const Eigen::EigenSolver<Eigen::MatrixXd> es(P, false);
  if (es.info() != Eigen::Success) {
    r.placed = false;
    return r;
  }
  const Eigen::VectorXcd lam = es.eigenvalues();
  const double k = 1.0 / static_cast<double>(cycle.size());
  r.eigenvalues.resize(lam.size());
  r.gamma.resize(lam.size());
  for (Eigen::Index i = 0; i < lam.size(); ++i) {
    // Per-step equivalent: |lambda|^(1/k) at the same phase divided by k.
    r.eigenvalues(i) = std::polar(std::pow(std::abs(lam(i)), k), std::arg(lam(i)) * k);
    r.gamma(i) = r.eigenvalues(i) - 1.0;
  }
  r.radius = r.eigenvalues.cwiseAbs().maxCoeff();
  r.margin = 1.0 - r.radius;
  r.stable = r.margin > kCertificateMarginRel * SlowestRate(config) * T;
  return r;
}

FrozenLoop Point(const ControllerConfig& config, const Eso& eso, const ControlLaw& law, double T,
                 int ch) {
  return ch >= 0 ? Analyze(config, eso, law, T, ch) : AnalyzeCycle(config, eso, law, T);
}

void CheckedOrThrow(const ControllerConfig& config) {
  // The unit's constructor validates every field with its own message.
  const ControllerUnit probe(config);
  (void)probe;
}

}  // namespace

FrozenLoop AnalyzeFrozenLoop(const ControllerConfig& config, double T_s, int channel) {
  CheckedOrThrow(config);
  if (!(T_s > 0.0 && std::isfinite(T_s))) {
    throw std::invalid_argument("AnalyzeFrozenLoop: T_s = " + Num("%g", T_s) + ": must be > 0");
  }
  const Eso eso(config.model, EsoConfigFor(config));
  if (channel < -1 || channel >= eso.channels()) {
    throw std::invalid_argument("AnalyzeFrozenLoop: channel " + std::to_string(channel) +
                                " out of range");
  }
  const ControlLaw law(config.model, config.law);
  return Point(config, eso, law, T_s, channel);
}

std::vector<double> CertificateGrid(double lo_s, double hi_s, int points_per_decade) {
  if (points_per_decade < 1) throw std::invalid_argument("points_per_decade must be >= 1");
  if (!(lo_s > 0.0 && hi_s >= lo_s && std::isfinite(hi_s))) {
    throw std::invalid_argument("CertificateGrid: need 0 < lo <= hi");
  }
  std::vector<double> g;
  // Points on the decade lattice 10^(k/ppd) strictly inside (lo, hi), plus both ends.
  g.push_back(lo_s);
  const double step = 1.0 / points_per_decade;
  for (double k = std::floor(std::log10(lo_s) / step) + 1;; k += 1.0) {
    const double t = std::pow(10.0, k * step);
    if (t >= hi_s * (1.0 - 1e-12)) break;
    if (t > lo_s * (1.0 + 1e-12)) g.push_back(t);
  }
  if (hi_s > lo_s) g.push_back(hi_s);
  return g;
}

CertificateReport CertifyDesign(const ControllerConfig& config, int points_per_decade) {
  CheckedOrThrow(config);
  const Eso eso(config.model, EsoConfigFor(config));
  const ControlLaw law(config.model, config.law);
  CertificateReport rep;
  rep.lo_s = std::max(config.interval.min_interval_s, 1e-6);
  rep.hi_s = config.interval.max_interval_s;
  if (rep.hi_s < rep.lo_s) rep.hi_s = rep.lo_s;
  const std::vector<double> grid = CertificateGrid(rep.lo_s, rep.hi_s, points_per_decade);
  // Each channel alone when every one sees the whole state and places alone (the paper's
  // case), else the fusion cycle (-1).
  std::vector<int> rows;
  if (eso.channels_full() && !eso.channels_fused()) {
    for (int ch = 0; ch < eso.channels(); ++ch) rows.push_back(ch);
  } else {
    rows.push_back(-1);
  }
  rep.certified = true;
  bool worst_set = false;
  for (const int row : rows) {
    double last_good = 0.0;
    for (const double T : grid) {
      const FrozenLoop p = Point(config, eso, law, T, row);
      rep.points.push_back(p);
      const bool good = p.placed && p.stable;
      if (p.placed && (!worst_set || p.radius > rep.worst_radius)) {
        worst_set = true;
        rep.worst_radius = p.radius;
        rep.worst_T_s = T;
        rep.worst_channel = row;
      }
      if (good) {
        last_good = T;
        continue;
      }
      if (!rep.certified) continue;  // keep the first failure, finish the sweep for the worst
      rep.certified = false;
      rep.first_bad_T_s = T;
      rep.first_bad_radius = p.placed ? p.radius : NAN;
      // Bisect the stability boundary between the last stable grid point and this one.
      if (last_good > 0.0) {
        double a = last_good, b = T;
        for (int it = 0; it < 60 && b / a > 1.0 + 1e-4; ++it) {
          const double mid = std::sqrt(a * b);
          const FrozenLoop q = Point(config, eso, law, mid, row);
          (q.placed && q.stable ? a : b) = mid;
        }
        rep.stable_below_s = a;
      }
      std::string msg;
      if (!p.placed) {
        msg = "pole placement fails at T = " + Seconds(T) + " s (" +
              (row >= 0 ? "sensor channel " + std::to_string(row) : "the fusion cycle") + ")";
      } else {
        msg = "closed loop unstable at T = " + Seconds(T) + " s (spectral radius " +
              Num("%.3g", p.radius) + ")";
      }
      if (rows.size() > 1) msg += " with sensor channel " + std::to_string(row) + " alone";
      if (row < 0) {
        msg += " over the nominal fusion cycle (" + std::to_string(NominalCycle(eso).size()) +
               " measurements of the sensor channels in stamp order at their nominal rates, "
               "or each once in turn without rates; mean interval T)";
      }
      rep.message = msg;
    }
  }
  if (!rep.certified) {
    std::string tail;
    if (worst_set && rep.worst_T_s != rep.first_bad_T_s) {
      tail += ", worst at T = " + Seconds(rep.worst_T_s) + " s (spectral radius " +
              Num("%.3g", rep.worst_radius) + ")";
    }
    if (rep.stable_below_s > 0.0) {
      tail += "; stable only below T = " + Seconds(rep.stable_below_s) + " s";
    }
    rep.message += tail +
                   " [frozen-interval closed loop, checked over T = " + Seconds(rep.lo_s) +
                   " .. " + Seconds(rep.hi_s) +
                   " s]: max_interval_s or the bandwidths must change, or set allow_uncertified";
  }
  return rep;
}

}  // namespace aemc::control
