// Tests of the reproducible random streams (aemc/plant/rng.h).
#include "aemc/plant/rng.h"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "stats.h"

namespace aemc::plant {
namespace {

using test::kSigmas;
using test::moments;

TEST(PlantRng, EngineIsTheStandardMt19937_64) {
  // [rand.predef]: the 10000th output of a default-constructed mt19937_64 (seed 5489) is
  // 9981545732273789042. Rng(5489) must produce the same raw stream.
  Rng rng(5489);
  std::uint64_t x = 0;
  for (int i = 0; i < 10000; ++i) x = rng.next_u64();
  EXPECT_EQ(x, 9981545732273789042ULL);
}

TEST(PlantRng, SameSeedSameStreamDifferentSeedDifferent) {
  Rng a(42), b(42), c(43);
  bool any_diff = false;
  for (int i = 0; i < 1000; ++i) {
    const double xa = a.normal(), xb = b.normal(), xc = c.normal();
    EXPECT_EQ(xa, xb);
    any_diff = any_diff || xa != xc;
    EXPECT_EQ(a.pareto(1.0, 2.0), b.pareto(1.0, 2.0));
    EXPECT_EQ(a.uniform01(), b.uniform01());
    c.pareto(1.0, 2.0);
    c.uniform01();
  }
  EXPECT_TRUE(any_diff);
}

TEST(PlantRng, DerivedSeedsAreDistinct) {
  EXPECT_NE(derive_seed(1, 1), derive_seed(1, 2));
  EXPECT_NE(derive_seed(1, 1), derive_seed(2, 1));
  EXPECT_NE(derive_seed(0, 0), 0U);
}

TEST(PlantRng, RunComponentSeedsAreTheSimulatorsSeeds) {
  // Expected values: the formula aemc-sim used before aemc-plant shared it, splitmix64 of
  // seed + 0x9E3779B97F4A7C15 * (component + 1) computed in Python with 64-bit wrap-around, so
  // every simulated figure in docs/results.md keeps its realisation.
  EXPECT_EQ(run_component_seed(1, RunComponent::kMass), 0xbeeb8da1658eec67ULL);
  EXPECT_EQ(run_component_seed(1, RunComponent::kRotary), 0xf893a2eefb32555eULL);
  EXPECT_EQ(run_component_seed(1, RunComponent::kUplink), 0x71c18690ee42c90bULL);
  EXPECT_EQ(run_component_seed(1, RunComponent::kDownlink), 0x71bb54d8d101b5b9ULL);
  EXPECT_EQ(run_component_seed(1, RunComponent::kSampling), 0xc34d0bff90150280ULL);
  EXPECT_EQ(run_component_seed(7, RunComponent::kUplink), 0x953aeb70673e29cbULL);
}

TEST(PlantRng, UniformRangeMeanVariance) {
  // U[0,1): mean 1/2, variance 1/12.
  Rng rng(7);
  std::vector<double> x(200000);
  for (double& v : x) {
    v = rng.uniform01();
    ASSERT_GE(v, 0.0);
    ASSERT_LT(v, 1.0);
  }
  const auto m = moments(x);
  EXPECT_NEAR(m.mean, 0.5, kSigmas * std::sqrt(1.0 / 12.0 / m.n));
  EXPECT_NEAR(m.var, 1.0 / 12.0, kSigmas * m.var_se);
  for (int i = 0; i < 1000; ++i) {
    const double v = rng.uniform01_open_low();
    ASSERT_GT(v, 0.0);
    ASSERT_LE(v, 1.0);
  }
}

TEST(PlantRng, NormalMeanVariance) {
  // N(0,1): mean 0 (se 1/sqrt(n)), variance 1 (se sqrt(2/n)); and E[x^4] = 3 in the
  // variance standard error check below.
  Rng rng(11);
  std::vector<double> x(200000);
  for (double& v : x) v = rng.normal(2.0, 3.0);
  const auto m = moments(x);
  EXPECT_NEAR(m.mean, 2.0, kSigmas * 3.0 / std::sqrt(m.n));
  EXPECT_NEAR(m.var, 9.0, kSigmas * 9.0 * std::sqrt(2.0 / m.n));
}

TEST(PlantRng, ParetoSupportAndMean) {
  // Pareto I, scale 2, shape 3: support [2, inf), mean 3*2/2 = 3,
  // variance scale^2 shape / ((shape-1)^2 (shape-2)) = 4*3/4 = 3.
  Rng rng(13);
  std::vector<double> x(200000);
  for (double& v : x) {
    v = rng.pareto(2.0, 3.0);
    ASSERT_GE(v, 2.0);
  }
  const auto m = moments(x);
  EXPECT_NEAR(m.mean, 3.0, kSigmas * std::sqrt(3.0 / m.n));
}

TEST(PlantRng, BernoulliEdgesAndRate) {
  Rng rng(17);
  int hits = 0;
  for (int i = 0; i < 10000; ++i) {
    EXPECT_FALSE(rng.bernoulli(0.0));
    EXPECT_TRUE(rng.bernoulli(1.0));
    hits += rng.bernoulli(0.3) ? 1 : 0;
  }
  EXPECT_NEAR(hits / 10000.0, 0.3, kSigmas * std::sqrt(0.3 * 0.7 / 10000.0));
}

}  // namespace
}  // namespace aemc::plant
