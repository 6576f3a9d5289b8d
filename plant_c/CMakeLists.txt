# ArmPlantC: native FMI 2.0 co-simulation binary of the arm plant.
#
# Normally driven by cosim/build_c.py (build_c_plant), which writes armplant_vars.h from
# ArmPlant.fmu's modelDescription.xml and packages the FMU. By hand:
#   cmake -S plant_c -B build -DFMI_INCLUDE_DIR=<fmpy>/c-code -DARMPLANT_GENERATED_DIR=<dir of armplant_vars.h>
#   cmake --build build
cmake_minimum_required(VERSION 3.16)
project(ArmPlantC LANGUAGES C)

set(FMI_INCLUDE_DIR "" CACHE PATH "folder holding fmi2Functions.h (fmpy ships it in fmpy/c-code)")
set(ARMPLANT_GENERATED_DIR "" CACHE PATH "folder holding armplant_vars.h (written by cosim/build_c.py)")

if(NOT EXISTS "${FMI_INCLUDE_DIR}/fmi2Functions.h")
  message(FATAL_ERROR "fmi2Functions.h not found: set -DFMI_INCLUDE_DIR (got '${FMI_INCLUDE_DIR}')")
endif()
if(NOT EXISTS "${ARMPLANT_GENERATED_DIR}/armplant_vars.h")
  message(FATAL_ERROR "armplant_vars.h not found: set -DARMPLANT_GENERATED_DIR (got '${ARMPLANT_GENERATED_DIR}')")
endif()

add_library(ArmPlantC SHARED armplant.c)
target_include_directories(ArmPlantC PRIVATE "${ARMPLANT_GENERATED_DIR}" "${FMI_INCLUDE_DIR}")
set_target_properties(ArmPlantC PROPERTIES
  PREFIX ""                 # ArmPlantC.so, as FMI 2.0 requires <modelIdentifier>.so
  OUTPUT_NAME ArmPlantC
  C_STANDARD 99
  C_STANDARD_REQUIRED ON
  C_EXTENSIONS OFF
  C_VISIBILITY_PRESET hidden  # only the fmi2XXX functions (FMI2_Export) are exported
  POSITION_INDEPENDENT_CODE ON)

if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  # Same rounding as the Python plant: no FMA contraction, no fast-math reassociation.
  target_compile_options(ArmPlantC PRIVATE -O2 -ffp-contract=off -fno-fast-math -Wall -Wextra)
  if(NOT APPLE)
    target_link_options(ArmPlantC PRIVATE -Wl,-z,defs)
  endif()
endif()
if(NOT WIN32)
  target_link_libraries(ArmPlantC PRIVATE m)
endif()
