// aemc-plant: the real-time paced plant client (all logic in aemc::plant_app).
#include "aemc/plant_app/cli.h"

int main(int argc, char** argv) { return aemc::plant_app::RunMain(argc, argv); }
