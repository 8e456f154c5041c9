# aemc-sim tests (in-process: the runner and the CLI as library functions).
aemc_add_test(NAME sim_test LABEL unit SOURCES sim_test.cpp LIBS aemc::sim TIMEOUT 300)
target_compile_definitions(sim_test PRIVATE AEMC_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config")
aemc_add_test(NAME sim_twoaxis_test LABEL unit SOURCES twoaxis_test.cpp LIBS aemc::sim TIMEOUT 120)
target_compile_definitions(sim_twoaxis_test PRIVATE AEMC_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config")
