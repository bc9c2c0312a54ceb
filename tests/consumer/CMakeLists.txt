# SPDX-License-Identifier: MIT
# A firmware-like consumer of an installed rigcal: find_package(rigcal) and link rigcal::rigcal.
cmake_minimum_required(VERSION 3.16)
project(rigcal_consumer C)
find_package(rigcal 0.1 REQUIRED)
add_executable(consumer consumer.c)
target_link_libraries(consumer PRIVATE rigcal::rigcal)
