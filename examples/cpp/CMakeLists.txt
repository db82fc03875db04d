# A C++ program that uses sasse as an installed package: this is all a consumer writes.
cmake_minimum_required(VERSION 3.18)
project(sasse_localize LANGUAGES CXX)

find_package(sasse CONFIG REQUIRED)

add_executable(sasse_localize sasse_localize.cpp)
target_link_libraries(sasse_localize PRIVATE sasse::sasse)
