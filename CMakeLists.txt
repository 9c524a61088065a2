cmake_minimum_required(VERSION 3.18)
project(grainlab LANGUAGES CXX)

# One CMake project, driven by scikit-build-core (pip install .).  The kernels are header-only
# under cpp/include; the only compiled sources are the pybind11 bindings.
option(GRAINLAB_OPENMP "Build the kernels with OpenMP" ON)
option(GRAINLAB_NATIVE "Tune for the build machine (-march=native)" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

# Eigen: a system install (Debian: libeigen3-dev) or the pip package cmeel-eigen, which the
# build requirements pull in so that a plain `pip install .` works on a fresh machine.
find_package(Eigen3 3.3 CONFIG QUIET NO_MODULE)
if(NOT Eigen3_FOUND)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c
            "import cmeel, os; print(os.path.join(os.path.dirname(os.path.dirname(cmeel.__file__)), 'cmeel.prefix'))"
    OUTPUT_VARIABLE GRAINLAB_CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
  find_package(Eigen3 3.3 CONFIG REQUIRED NO_MODULE HINTS "${GRAINLAB_CMEEL_PREFIX}")
endif()
message(STATUS "grainlab: Eigen ${Eigen3_VERSION} from ${Eigen3_DIR}")

pybind11_add_module(_core
  cpp/bindings/module.cpp
  cpp/bindings/bind_tomo.cpp
  cpp/bindings/bind_dem.cpp
)
target_include_directories(_core PRIVATE cpp/include)
target_link_libraries(_core PRIVATE Eigen3::Eigen)
target_compile_definitions(_core PRIVATE EIGEN_MPL2_ONLY)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(_core PRIVATE -Wall -Wextra -Wno-unknown-pragmas)
  if(GRAINLAB_NATIVE)
    target_compile_options(_core PRIVATE -march=native)
  endif()
endif()

if(GRAINLAB_OPENMP)
  find_package(OpenMP COMPONENTS CXX)
  if(OpenMP_CXX_FOUND)
    target_link_libraries(_core PRIVATE OpenMP::OpenMP_CXX)
    target_compile_definitions(_core PRIVATE GRAINLAB_HAS_OPENMP)
    message(STATUS "grainlab: OpenMP ${OpenMP_CXX_VERSION}")
  else()
    message(WARNING "grainlab: OpenMP not found, building the kernels serial")
  endif()
endif()

install(TARGETS _core LIBRARY DESTINATION grainlab)
