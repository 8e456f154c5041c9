// A plant on the aemc C++ SDK. "Your hardware" is the Hardware class: a position sensor and a
// force actuator on a 50 kg mass, simulated here (the paper's Table II plant, config/cil.json).
// On a real rig, replace ReadPositionM() and SetForceN() by your ADC read and DAC write; the
// rest stays.
//
//   cpp_plant --config examples/cpp_plant/plant.json --broker tcp://127.0.0.1:1883
//
// with an aemc-server serving plant cil1 (config/server.json) on the same broker.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iostream>
#include <mutex>
#include <random>
#include <vector>

#include "aemc/plant_sdk/plant_client.h"
#include "aemc/plant_sdk/signals.h"

namespace {

using Clock = std::chrono::steady_clock;

/// m x'' = u + n_a, integrated exactly for the piecewise constant force on the steady clock.
/// The actuator noise (power P_na, band-limited: variance P_na / 1 ms, held for 1 ms) and the
/// sensor noise (variance P_ns / T per sample) are those of the Table II plant.
class Hardware {
 public:
  Hardware(double mass_kg, double actuator_noise_power, double sensor_noise_power, double period_s,
           unsigned seed)
      : m_(mass_kg),
        sigma_a_(std::sqrt(actuator_noise_power / kNoiseStepS)),
        sigma_s_(std::sqrt(sensor_noise_power / period_s)),
        rng_a_(2 * seed),
        rng_s_(2 * seed + 1),
        t_(Clock::now()),
        noise_until_(t_) {}

  /// The sensor: position [m] with its noise. Called by the SDK at each sample.
  double ReadPositionM() {
    const std::lock_guard<std::mutex> lock(mu_);
    Advance(Clock::now());
    const double y = x_ + sigma_s_ * normal_(rng_s_);
    trace_.push_back({std::chrono::duration<double>(t_.time_since_epoch()).count(), x_, y, u_});
    return y;
  }

  /// The actuator: force [N]. Called by the SDK whenever the value in force changes.
  void SetForceN(double u) {
    const std::lock_guard<std::mutex> lock(mu_);
    Advance(Clock::now());
    u_ = u;
  }

  /// t (steady clock, s), true position, measured position, force: one row per sample.
  void WriteTrace(const std::string& file) const {
    std::ofstream f(file);
    f << "t_monotonic_s,x_true,y_meas,u\n";
    f.precision(12);
    for (const Row& r : trace_) f << r.t_s << ',' << r.x << ',' << r.y << ',' << r.u << '\n';
  }

 private:
  static constexpr double kNoiseStepS = 1e-3;
  struct Row {
    double t_s, x, y, u;
  };

  void Advance(Clock::time_point t) {
    while (t_ < t) {
      if (t_ >= noise_until_) {
        noise_ = sigma_a_ * normal_(rng_a_);
        noise_until_ += std::chrono::microseconds(1000);
        if (noise_until_ <= t_) noise_until_ = t_ + std::chrono::microseconds(1000);
      }
      const Clock::time_point next = std::min(t, noise_until_);
      const double h = std::chrono::duration<double>(next - t_).count();
      const double a = (u_ + noise_) / m_;
      x_ += v_ * h + 0.5 * a * h * h;
      v_ += a * h;
      t_ = next;
    }
  }

  const double m_, sigma_a_, sigma_s_;
  std::mt19937_64 rng_a_, rng_s_;
  std::normal_distribution<double> normal_;
  std::mutex mu_;
  Clock::time_point t_, noise_until_;
  double x_ = 0.0, v_ = 0.0, u_ = 0.0, noise_ = 0.0;
  std::vector<Row> trace_;
};

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"A plant on the aemc C++ SDK (a simulated 50 kg mass)"};
  std::string config_file, broker, summary_file, trace_file;
  double duration_s = 0.0;
  unsigned seed = 1;
  bool no_noise = false;
  app.add_option("--config", config_file, "SDK config (JSON)")->required();
  app.add_option("--broker", broker, "overrides broker.uri");
  app.add_option("--duration", duration_s, "seconds (0: until SIGINT/SIGTERM)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--seed", seed, "noise seed");
  app.add_flag("--no-noise", no_noise, "no actuator or sensor noise");
  app.add_option("--summary", summary_file, "write the SDK's counters as JSON here");
  app.add_option("--trace", trace_file, "write t_monotonic_s,x_true,y_meas,u as CSV here");
  CLI11_PARSE(app, argc, argv);

  // First, so that the MQTT client's threads start with SIGINT/SIGTERM blocked.
  std::atomic<aemc::plant_sdk::PlantClient*> running{nullptr};
  aemc::plant_sdk::SignalStop on_signal([&](int) {
    if (aemc::plant_sdk::PlantClient* p = running.load()) p->RequestStop();
  });

  aemc::plant_sdk::PlantClientConfig config;
  try {
    config = aemc::plant_sdk::LoadPlantClientConfig(config_file);
    if (!broker.empty()) config.broker.uri = broker;
    config.Validate();
  } catch (const std::exception& e) {
    std::cerr << "cpp_plant: " << e.what() << "\n";
    return 3;
  }

  const double noise = no_noise ? 0.0 : 1.0;
  Hardware hw(50.0, 1e-4 * noise, 0.1 * noise, static_cast<double>(config.period_us) * 1e-6, seed);
  aemc::plant_sdk::PlantClient plant(config,
                                     [&](const std::vector<double>& u) { hw.SetForceN(u[0]); });
  running = &plant;
  plant.Start();
  if (!plant.WaitConnected(
          std::chrono::milliseconds(static_cast<long>(config.broker.connect_wait_s * 1000.0)))) {
    std::cerr << "cpp_plant: not connected to " << config.broker.uri << " yet (still trying)\n";
  }
  plant.Run(
      [&] {
        return aemc::plant_sdk::Reading{{hw.ReadPositionM()}, std::nullopt};
      },
      duration_s);
  running = nullptr;
  plant.Stop();

  const nlohmann::json summary = plant.counters().ToJson();
  std::cout << summary.dump() << "\n";
  if (!summary_file.empty()) std::ofstream(summary_file) << summary.dump(1) << "\n";
  if (!trace_file.empty()) hw.WriteTrace(trace_file);
  return 0;
}
