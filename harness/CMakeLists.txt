# Closed-loop test harness for a generated solver folder (built by `nmpc-codegen verify`).
#   cmake -S harness -B build -DNMPC_GENERATED_DIR=<generated folder> \
#         -DNMPC_SUPPORT_DIR=<support folder> -DNMPC_TARGET=<problem prefix>
# The support folder (written by nmpc-codegen) holds the plant and scenario reference in C
# and harness_adapter.hpp, the binding of main.cpp to the solver's API.
cmake_minimum_required(VERSION 3.13)
project(nmpc_harness LANGUAGES C CXX)

set(NMPC_GENERATED_DIR "" CACHE PATH "Generated solver folder")
set(NMPC_SUPPORT_DIR "" CACHE PATH "Harness support folder")
set(NMPC_TARGET "" CACHE STRING "Library target of the generated folder (the problem prefix)")
foreach(var NMPC_GENERATED_DIR NMPC_SUPPORT_DIR NMPC_TARGET)
    if(NOT ${var})
        message(FATAL_ERROR "set -D${var}=...")
    endif()
endforeach()

# The generated folder is used exactly as a firmware tree would use it.
add_subdirectory(${NMPC_GENERATED_DIR} solver)

file(GLOB NMPC_SUPPORT_SOURCES ${NMPC_SUPPORT_DIR}/*.c)
add_executable(nmpc_harness main.cpp ${NMPC_SUPPORT_SOURCES})
target_include_directories(nmpc_harness PRIVATE ${NMPC_SUPPORT_DIR})
target_link_libraries(nmpc_harness PRIVATE ${NMPC_TARGET})
set_target_properties(nmpc_harness PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON
                      C_STANDARD 99 C_EXTENSIONS OFF)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    # main.cpp is the test instrument, not the product: unoptimized it compiles in half the
    # time (the suite builds a hundred harnesses); the solver folder and the plant's C keep
    # the flags given (-ffp-contract=off and IEEE arithmetic: the same numbers at any -O).
    target_compile_options(nmpc_harness PRIVATE -Wall -Wextra $<$<COMPILE_LANGUAGE:CXX>:-O0>)
endif()

# The generated GMRES against Eigen's dense LU (mode gmres_check): its own target, built on
# request (cmake --build ... --target nmpc_gmres_check), so that the other modes compile
# without Eigen.
find_package(Eigen3 3.3 QUIET NO_MODULE)
if(Eigen3_FOUND)
    add_executable(nmpc_gmres_check EXCLUDE_FROM_ALL main.cpp ${NMPC_SUPPORT_SOURCES})
    target_include_directories(nmpc_gmres_check PRIVATE ${NMPC_SUPPORT_DIR})
    target_compile_definitions(nmpc_gmres_check PRIVATE NMPC_GMRES_CHECK)
    target_link_libraries(nmpc_gmres_check PRIVATE ${NMPC_TARGET} Eigen3::Eigen)
    set_target_properties(nmpc_gmres_check PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON
                          C_STANDARD 99 C_EXTENSIONS OFF)
endif()

# libFuzzer target over the API (clang): -DNMPC_FUZZ=ON
option(NMPC_FUZZ "Build the libFuzzer target nmpc_fuzz (clang)" OFF)
if(NMPC_FUZZ)
    add_executable(nmpc_fuzz fuzz.cpp ${NMPC_SUPPORT_SOURCES})
    target_include_directories(nmpc_fuzz PRIVATE ${NMPC_SUPPORT_DIR})
    target_link_libraries(nmpc_fuzz PRIVATE ${NMPC_TARGET})
    set_target_properties(nmpc_fuzz PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON)
    target_compile_options(nmpc_fuzz PRIVATE -fsanitize=fuzzer,address,undefined
                           -fno-sanitize-recover=all)
    target_link_options(nmpc_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
endif()
