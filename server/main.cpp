// aemc-server: the daemon that closes control loops over MQTT (all logic in aemc::server).
#include "aemc/server/cli.h"

int main(int argc, char** argv) { return aemc::server::RunMain(argc, argv); }
