cmake_minimum_required(VERSION 3.18)
project(fire3d_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

set(FIRE3D_CUDA "OFF" CACHE STRING "Build the CUDA kernels: OFF (CPU only), AUTO (when nvcc works), ON (required)")

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

set(FIRE3D_WITH_CUDA OFF)
if(NOT FIRE3D_CUDA STREQUAL "OFF")
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
      # H100/H200 machine code plus PTX that newer cards compile at load; set it for other cards.
      set(CMAKE_CUDA_ARCHITECTURES "90")
    endif()
    enable_language(CUDA)
    set(FIRE3D_WITH_CUDA ON)
  elseif(FIRE3D_CUDA STREQUAL "ON")
    message(FATAL_ERROR "FIRE3D_CUDA=ON but no working CUDA compiler (nvcc) was found")
  else()
    message(STATUS "fire3d_native: no working nvcc, building the CPU kernels only")
  endif()
endif()

set(FIRE3D_SOURCES
  src/bindings.cpp
  src/meshing/surface_nets_cpu.cpp
  src/meshing/decimate_cpu.cpp
  src/baking/bake_cpu.cpp
  src/carving/nearest_cpu.cpp
  src/carving/visibility_cpu.cpp)
# Plane-sweep stereo (RGB-only captures): CPU only; the GPU path is torch (backend.capture.rgb.stereo).
list(APPEND FIRE3D_SOURCES src/stereo/plane_sweep_cpu.cpp)
# No errno from sqrt, so its loops vectorise (the kernel never takes the root of a negative).
set_source_files_properties(src/stereo/plane_sweep_cpu.cpp src/baking/bake_cpu.cpp PROPERTIES COMPILE_OPTIONS -fno-math-errno)
if(FIRE3D_WITH_CUDA)
  list(APPEND FIRE3D_SOURCES src/meshing/surface_nets_cuda.cu src/baking/bake_cuda.cu)
endif()

nanobind_add_module(_core NB_STATIC ${FIRE3D_SOURCES})
target_include_directories(_core PRIVATE src)
target_link_libraries(_core PRIVATE OpenMP::OpenMP_CXX)
if(FIRE3D_WITH_CUDA)
  target_compile_definitions(_core PRIVATE FIRE3D_WITH_CUDA=1)
  set_target_properties(_core PROPERTIES CUDA_RUNTIME_LIBRARY Static CUDA_SEPARABLE_COMPILATION OFF)
  # Same per-element arithmetic as the CPU: no fused multiply-add contraction differences where avoidable.
  target_compile_options(_core PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:--fmad=false -O3>)
endif()
target_compile_options(_core PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-O3 -ffp-contract=off>)

install(TARGETS _core LIBRARY DESTINATION fire3d_native)
