// aemc-sim entry point.
#include <iostream>

#include "aemc/sim/cli.h"

int main(int argc, char** argv) {
  return aemc::sim::SimMain(std::vector<std::string>(argv, argv + argc), std::cout, std::cerr);
}
