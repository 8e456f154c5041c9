// aemc-sim command line: one run, --compare (every controller), or --sweep.
#include "aemc/sim/cli.h"

#include <CLI/CLI.hpp>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>

#include "aemc/proto/controller_config.h"
#include "aemc/sim/runner.h"

namespace aemc::sim {

namespace {

struct Overrides {
  double control_bw = -1, observer_bw = -1;
  double uplink_delay_s = -1, downlink_delay_s = -1, loss = -1, burst_loss = -1,
         burst_length = 4.0, jitter_s = -1;
  std::string estimate_for_command;  // empty: the scenario's
  double gain_interval_max_s = -1;
  double gain_gap_min_s = -1;
};

void Apply(const Overrides& o, Scenario* s) {
  if (s->plant == PlantKind::kMatrices) {
    // Its controller is given explicitly: the design's overrides would be silently ignored.
    for (const auto& [flag, set] :
         {std::pair<const char*, bool>{"--control-bandwidth", o.control_bw > 0},
          {"--observer-bandwidth", o.observer_bw > 0},
          {"--gain-interval-max", o.gain_interval_max_s >= 0},
          {"--gain-gap-min", o.gain_gap_min_s >= 0},
          {"--estimate-for-command", !o.estimate_for_command.empty()}}) {
      if (set) {
        throw std::invalid_argument(std::string(flag) +
                                    ": not for plant.kind \"matrices\" (the scenario's "
                                    "controller is given explicitly; edit it there)");
      }
    }
  }
  if (o.control_bw > 0) s->design.control_bandwidth_rad_s = o.control_bw;
  if (o.observer_bw > 0) s->design.observer_bandwidth_rad_s = o.observer_bw;
  if (o.gain_interval_max_s >= 0) s->design.gain_interval_max_s = o.gain_interval_max_s;
  if (o.gain_gap_min_s >= 0) s->design.gain_gap_min_s = o.gain_gap_min_s;
  if (!o.estimate_for_command.empty()) {
    s->design.estimate_for_command = o.estimate_for_command == "predictor"
                                         ? control::CommandEstimate::kPredictor
                                         : control::CommandEstimate::kFiltered;
  }
  if (o.uplink_delay_s >= 0) s->uplink.delay_s = o.uplink_delay_s;
  if (o.downlink_delay_s >= 0) s->downlink.delay_s = o.downlink_delay_s;
  if (o.loss >= 0) {
    plant::SetBernoulliLoss(&s->uplink, o.loss);
    plant::SetBernoulliLoss(&s->downlink, o.loss);
  }
  if (o.burst_loss >= 0) {
    plant::SetBurstLoss(&s->uplink, o.burst_loss, o.burst_length);
    plant::SetBurstLoss(&s->downlink, o.burst_loss, o.burst_length);
  }
  if (o.jitter_s >= 0) {
    plant::SetUniformJitter(&s->uplink, o.jitter_s);
    plant::SetUniformJitter(&s->downlink, o.jitter_s);
  }
}

std::string Fmt(double v, int prec = 4) {
  if (!std::isfinite(v)) return "-";
  std::ostringstream os;
  os << std::setprecision(prec) << v;
  return os.str();
}

void PrintTable(std::ostream& out, const std::vector<Summary>& rows) {
  out << std::left << std::setw(18) << "controller" << std::right << std::setw(12) << "track_rms"
      << std::setw(12) << "track_max" << std::setw(12) << "est_rms" << std::setw(10) << "settle_s"
      << std::setw(8) << "stable" << std::setw(9) << "up_drop" << std::setw(10) << "down_drop"
      << std::setw(10) << "fallback" << '\n';
  for (const Summary& s : rows) {
    out << std::left << std::setw(18) << s.controller << std::right << std::setw(12)
        << Fmt(s.tracking_rms) << std::setw(12) << Fmt(s.tracking_max) << std::setw(12)
        << Fmt(s.estimation_rms) << std::setw(10) << Fmt(s.settling_time_s, 3) << std::setw(8)
        << (s.stable ? "yes" : "NO") << std::setw(9) << s.uplink_dropped << std::setw(10)
        << s.downlink_dropped << std::setw(10) << s.fallbacks << '\n';
  }
}

}  // namespace

int SimMain(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  CLI::App app{"aemc-sim: asynchronous EMC case studies in simulated time"};
  std::string config, controller = "async-emc", summary_json, trace_csv, sweep;
  std::uint64_t seed = 1;
  double duration = -1;
  bool compare = false, quiet = false;
  Overrides o;
  app.add_option("--config", config, "scenario JSON (config/cil.json, config/rotary.json)")
      ->required();
  app.add_option("--controller", controller,
                 "async-emc | async-emc-nocomp | fixed-emc | ladrc | pid");
  app.add_option("--seed", seed, "seed mixed into every random component");
  app.add_option("--duration", duration, "simulated seconds (overrides the scenario)")
      ->check(CLI::PositiveNumber);
  app.add_option("--control-bandwidth", o.control_bw,
                 "every controller's control bandwidth [rad/s] (overrides the design)")
      ->check(CLI::PositiveNumber);
  app.add_option("--observer-bandwidth", o.observer_bw,
                 "every controller's observer bandwidth [rad/s] (overrides the design)")
      ->check(CLI::PositiveNumber);
  app.add_option("--estimate-for-command", o.estimate_for_command,
                 "filtered | predictor: the EMC variants' command estimate (overrides the design)")
      ->check(CLI::IsMember({"filtered", "predictor"}));
  app.add_option("--gain-interval-max", o.gain_interval_max_s,
                 "async-emc's loss-aware ESO gains above this interval [s], 0 = off "
                 "(overrides the design)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--gain-gap-min", o.gain_gap_min_s,
                 "the loss-aware gains only for intervals longer than this [s], 0 = all above "
                 "--gain-interval-max (overrides the design)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--uplink-delay", o.uplink_delay_s, "constant uplink delay [s]")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--downlink-delay", o.downlink_delay_s, "constant downlink delay [s]")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--loss", o.loss, "Bernoulli loss probability on both links")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--burst-loss", o.burst_loss,
                 "Gilbert-Elliott mean loss on both links (mean burst --burst-length)")
      ->check(CLI::Range(0.0, 0.95));
  app.add_option("--burst-length", o.burst_length, "mean loss burst length [packets]")
      ->check(CLI::Range(1.0, 1000.0));
  app.add_option("--jitter", o.jitter_s, "uniform jitter [0, J] s on both links")
      ->check(CLI::Range(0.0, 10.0));
  app.add_option("--summary-json", summary_json, "write the summary (or all summaries) here");
  app.add_option("--trace-csv", trace_csv, "write the trace of the (single) run here");
  app.add_flag("--compare", compare, "run every controller on identical seeds and impairments");
  app.add_option("--sweep", sweep, "loss | burst | jitter: every controller over a range")
      ->check(CLI::IsMember({"loss", "burst", "jitter"}));
  app.add_flag("--quiet", quiet, "no progress line");

  std::vector<const char*> argv;
  for (const auto& a : args) argv.push_back(a.c_str());
  try {
    app.parse(static_cast<int>(argv.size()), argv.data());
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) {
      out << app.help();
      return 0;
    }
    err << "aemc-sim: " << e.what() << "\n";
    return 2;
  }

  Scenario s;
  try {
    s = ParseScenario(proto::ReadJsonFile(config), "scenario");
    Apply(o, &s);
    if (duration > 0) s.duration_s = duration;
    control::ControllerUnit probe(EmcConfig(s));  // the overridden design must still be valid
    // ... and certified (ParseScenario certified the file's design; the overrides may change it).
    const std::string warning = CertifyScenario(s, "scenario");
    if (!warning.empty()) err << "aemc-sim: warning: " << warning << "\n";
    s.uplink.validate("--uplink-delay/--loss/--jitter (uplink)");
    s.downlink.validate("--downlink-delay/--loss/--jitter (downlink)");
    MakeController(controller, s);
  } catch (const std::invalid_argument& e) {
    err << "aemc-sim: " << e.what() << "\n";
    return 3;
  }

  RunOptions opt;
  opt.seed = seed;
  if (!quiet) {
    opt.progress = [&err](double t, double d) {
      err << "\r[aemc-sim] t = " << std::fixed << std::setprecision(1) << t << " / " << d
          << " s" << std::flush;
    };
  }
  try {
    nlohmann::json all = nlohmann::json::array();
    if (!sweep.empty()) {
      std::vector<double> values = sweep == "jitter"
                                       ? std::vector<double>{0, 0.005, 0.01, 0.015, 0.02}
                                       : std::vector<double>{0, 0.1, 0.2, 0.3, 0.4, 0.5};
      for (double v : values) {
        Scenario sv = s;
        Overrides ov;
        (sweep == "loss" ? ov.loss : sweep == "burst" ? ov.burst_loss : ov.jitter_s) = v;
        ov.burst_length = o.burst_length;
        Apply(ov, &sv);
        out << "== " << sweep << " = " << v << "\n";
        std::vector<Summary> rows;
        for (const auto& name : ControllerNames()) {
          rows.push_back(Run(sv, name, opt).summary);
          nlohmann::json j = rows.back().ToJson();
          j["sweep"] = {{"kind", sweep}, {"value", v}};
          all.push_back(j);
        }
        PrintTable(out, rows);
      }
    } else if (compare) {
      std::vector<Summary> rows;
      for (const auto& name : ControllerNames()) {
        rows.push_back(Run(s, name, opt).summary);
        all.push_back(rows.back().ToJson());
      }
      if (!quiet) err << "\n";
      PrintTable(out, rows);
    } else {
      opt.keep_trace = !trace_csv.empty();
      const RunResult r = Run(s, controller, opt);
      if (!quiet) err << "\n";
      PrintTable(out, {r.summary});
      out << "T_i: mean " << Fmt(r.summary.Ti_mean_s * 1e3) << " ms, std "
          << Fmt(r.summary.Ti_std_s * 1e3) << " ms, max " << Fmt(r.summary.Ti_max_s * 1e3)
          << " ms; learned loop delay " << Fmt(r.summary.loop_delay_s, 4) << " s\n";
      all = r.summary.ToJson();
      if (!trace_csv.empty()) {
        std::ofstream f(trace_csv);
        if (!f) {
          err << "aemc-sim: --trace-csv: cannot write " << trace_csv << "\n";
          return 1;
        }
        WriteTraceCsv(f, r.trace);
      }
    }
    if (!summary_json.empty()) {
      std::ofstream f(summary_json);
      if (!f) {
        err << "aemc-sim: --summary-json: cannot write " << summary_json << "\n";
        return 1;
      }
      f << all.dump(2) << "\n";
    }
  } catch (const std::exception& e) {
    err << "aemc-sim: " << e.what() << "\n";
    return 1;
  }
  return 0;
}

}  // namespace aemc::sim
