// Tests of the disturbance profile (aemc/plant/disturbance.h).
#include "aemc/plant/disturbance.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>

namespace aemc::plant {
namespace {

constexpr double kPi = 3.14159265358979323846;

TEST(PlantDisturbance, EmptyIsZero) {
  const DisturbanceProfile d;
  EXPECT_EQ(d.at(0.0), 0.0);
  EXPECT_EQ(d.at(12.3), 0.0);
  EXPECT_TRUE(d.piecewise_constant());
  EXPECT_TRUE(d.breakpoints_us().empty());
}

TEST(PlantDisturbance, TermsAddUp) {
  DisturbanceProfile d;
  d.steps.push_back({1.0, 2.0});
  d.ramps.push_back({2.0, 0.5});
  d.sinusoids.push_back({3.0, 0.25, 0.0});  // 3 sin(pi t / 2)
  EXPECT_DOUBLE_EQ(d.at(0.0), 0.0);
  // t = 1: step on (its onset is inclusive), ramp off, sin(pi/2) = 1.
  EXPECT_DOUBLE_EQ(d.at(1.0), 2.0 + 3.0);
  // t = 4: step 2, ramp 0.5 * 2 = 1, sin(2 pi) = 0.
  EXPECT_NEAR(d.at(4.0), 3.0, 1e-12);
  // t = 0.999: only the sinusoid, 3 sin(pi 0.999 / 2).
  EXPECT_DOUBLE_EQ(d.at(0.999), 3.0 * std::sin(kPi * 0.999 / 2.0));
  EXPECT_FALSE(d.piecewise_constant());
}

TEST(PlantDisturbance, PiecewiseConstantAndBreakpoints) {
  DisturbanceProfile d;
  d.steps.push_back({0.5, 1.0});
  d.steps.push_back({0.1234564, -1.0});  // rounds to 123456 us
  d.ramps.push_back({0.5, 0.0});         // zero slope: still piecewise constant, same onset
  EXPECT_TRUE(d.piecewise_constant());
  const auto bp = d.breakpoints_us();
  ASSERT_EQ(bp.size(), 2U);
  EXPECT_EQ(bp[0], 123456);
  EXPECT_EQ(bp[1], 500000);
  d.sinusoids.push_back({0.0, 5.0, 0.0});  // zero amplitude
  EXPECT_TRUE(d.piecewise_constant());
  d.sinusoids.back().amplitude = 1e-9;
  EXPECT_FALSE(d.piecewise_constant());
}

std::string message_of(const DisturbanceProfile& d) {
  try {
    d.validate("dist");
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(PlantDisturbance, ValidateNamesTheField) {
  DisturbanceProfile d;
  d.steps.push_back({0.0, 1.0});
  d.steps.push_back({0.0, std::nan("")});
  EXPECT_NE(message_of(d).find("dist.steps[1].amplitude = nan"), std::string::npos)
      << message_of(d);
  d.steps.pop_back();
  d.sinusoids.push_back({1.0, -2.0, 0.0});
  EXPECT_NE(message_of(d).find("dist.sinusoids[0].freq_hz = -2"), std::string::npos)
      << message_of(d);
  d.sinusoids.back().freq_hz = 2.0;
  EXPECT_EQ(message_of(d), "");
}

}  // namespace
}  // namespace aemc::plant
