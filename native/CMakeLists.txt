# Native FMI 2.0 co-simulation FMUs: the shared layer fmi2/fmi2_layer.c plus one model file,
# <MODEL_DIR>/model.c, built into <MODEL_IDENTIFIER>.so (.dylib, .dll).
#
# Normally driven by cosim/build/native.py (build_c_fmu), which writes model_vars.h from the
# twin FMU's modelDescription.xml and packages the FMU. By hand, from this folder or from an
# FMU's sources/ (which holds this file, fmi2/, the model folder and model_vars.h):
#   cmake -S <this folder> -B build -DFMI_INCLUDE_DIR=<fmpy>/c-code -DMODEL_IDENTIFIER=<identifier> \
#         -DMODEL_DIR=<model folder> [-DMODEL_GENERATED_DIR=<dir of model_vars.h>]
#   cmake --build build
cmake_minimum_required(VERSION 3.16)

set(MODEL_IDENTIFIER "" CACHE STRING "FMI modelIdentifier: names the library")
# STRING, not PATH: a relative MODEL_DIR means relative to this folder, not to the caller's.
set(MODEL_DIR "" CACHE STRING "folder holding the model file model.c (absolute, or relative to this folder)")
set(MODEL_GENERATED_DIR "" CACHE PATH "folder holding model_vars.h (default: this folder, as in sources/)")
set(FMI_INCLUDE_DIR "" CACHE PATH "folder holding fmi2Functions.h (fmpy ships it in fmpy/c-code)")

if(NOT MODEL_IDENTIFIER MATCHES "^[A-Za-z_][A-Za-z0-9_]*$")
  message(FATAL_ERROR "set -DMODEL_IDENTIFIER to a C identifier (got '${MODEL_IDENTIFIER}')")
endif()
project(${MODEL_IDENTIFIER} LANGUAGES C)

if(NOT IS_ABSOLUTE "${MODEL_DIR}")
  set(MODEL_DIR "${CMAKE_CURRENT_SOURCE_DIR}/${MODEL_DIR}")
endif()
if(MODEL_GENERATED_DIR STREQUAL "")
  set(MODEL_GENERATED_DIR "${CMAKE_CURRENT_SOURCE_DIR}")
endif()
if(NOT EXISTS "${FMI_INCLUDE_DIR}/fmi2Functions.h")
  message(FATAL_ERROR "fmi2Functions.h not found: set -DFMI_INCLUDE_DIR (got '${FMI_INCLUDE_DIR}')")
endif()
if(NOT EXISTS "${MODEL_DIR}/model.c")
  message(FATAL_ERROR "model.c not found: set -DMODEL_DIR (got '${MODEL_DIR}')")
endif()
if(NOT EXISTS "${MODEL_GENERATED_DIR}/model_vars.h")
  message(FATAL_ERROR "model_vars.h not found: set -DMODEL_GENERATED_DIR (got '${MODEL_GENERATED_DIR}')")
endif()

add_library(${MODEL_IDENTIFIER} SHARED fmi2/fmi2_layer.c "${MODEL_DIR}/model.c")
# This folder first: models include "fmi2/fmi2_model.h", the same path as in an FMU's sources/.
target_include_directories(${MODEL_IDENTIFIER} PRIVATE
  "${CMAKE_CURRENT_SOURCE_DIR}" "${MODEL_GENERATED_DIR}" "${FMI_INCLUDE_DIR}")
set_target_properties(${MODEL_IDENTIFIER} PROPERTIES
  PREFIX ""                 # <modelIdentifier>.so, as FMI 2.0 requires
  OUTPUT_NAME ${MODEL_IDENTIFIER}
  C_STANDARD 99
  C_STANDARD_REQUIRED ON
  C_EXTENSIONS OFF
  C_VISIBILITY_PRESET hidden  # only the fmi2XXX functions (FMI2_Export) are exported, not the hooks
  POSITION_INDEPENDENT_CODE ON)

if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  # Same rounding as a Python twin: no FMA contraction, no fast-math reassociation.
  target_compile_options(${MODEL_IDENTIFIER} PRIVATE -O2 -ffp-contract=off -fno-fast-math -Wall -Wextra)
  if(NOT APPLE)
    target_link_options(${MODEL_IDENTIFIER} PRIVATE -Wl,-z,defs)  # a missing hook fails the link
  endif()
endif()
if(NOT WIN32)
  target_link_libraries(${MODEL_IDENTIFIER} PRIVATE m)
endif()
