# examples/cpp_plant: a plant on the C++ SDK (aemc::plant_sdk), run by tests/examples.
add_executable(cpp_plant main.cpp)
target_link_libraries(cpp_plant PRIVATE aemc::plant_sdk CLI11::CLI11)
aemc_target_settings(cpp_plant)
