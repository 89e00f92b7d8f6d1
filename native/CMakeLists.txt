# The compiled controller step (a3cqp_step): C++ on Pinocchio's and PIQP's headers, bound with
# nanobind. Built by scikit-build-core (native/pyproject.toml) into the environment that has the
# `pin` wheel: its cmeel.prefix holds Pinocchio's and Boost's headers and libraries, and, from the
# build requirements, Eigen's (cmeel-eigen) and urdfdom's (cmeel-urdfdom-headers).
cmake_minimum_required(VERSION 3.18...3.30)
project(a3cqp_step LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)

# The cmeel prefix of the environment that builds (and later runs) the module.
execute_process(COMMAND "${Python_EXECUTABLE}" -c
                "import os, sysconfig; print(os.path.join(sysconfig.get_paths()['purelib'], 'cmeel.prefix'))"
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE CMEEL_PREFIX)
foreach(required include/pinocchio include/eigen3/Eigen include/urdfdom_headers/urdf_model
                 lib/libpinocchio_default.so lib/libpinocchio_parsers.so)
  if(NOT EXISTS "${CMEEL_PREFIX}/${required}")
    message(FATAL_ERROR "a3cqp_step: ${CMEEL_PREFIX}/${required} is missing: install the build requirements "
                        "first (pip install -e '.[native]' at the repository root), then build without "
                        "isolation (pip install --no-build-isolation ./native)")
  endif()
endforeach()

# PIQP 0.7.0's headers (header-only use): from PIQP_INCLUDE_DIR, else from its source distribution.
set(PIQP_VERSION 0.7.0)
if(NOT PIQP_INCLUDE_DIR)
  set(piqp_src "${CMAKE_BINARY_DIR}/piqp-${PIQP_VERSION}")
  if(NOT EXISTS "${piqp_src}/include/piqp/piqp.hpp")
    execute_process(COMMAND "${Python_EXECUTABLE}" -m pip download --quiet --no-deps --no-binary :all:
                            "piqp==${PIQP_VERSION}" -d "${CMAKE_BINARY_DIR}"
                    RESULT_VARIABLE piqp_rc)
    if(NOT piqp_rc EQUAL 0)
      message(FATAL_ERROR "a3cqp_step: could not download piqp==${PIQP_VERSION}'s source distribution "
                          "(set -DPIQP_INCLUDE_DIR=<dir with piqp/piqp.hpp> to use headers at hand)")
    endif()
    file(ARCHIVE_EXTRACT INPUT "${CMAKE_BINARY_DIR}/piqp-${PIQP_VERSION}.tar.gz" DESTINATION "${CMAKE_BINARY_DIR}"
         PATTERNS "piqp-${PIQP_VERSION}/include")
  endif()
  set(PIQP_INCLUDE_DIR "${piqp_src}/include")
endif()

nanobind_add_module(a3cqp_step NB_STATIC src/bindings.cpp src/controller.cpp src/model.cpp)
# no fused multiply-adds: the limits' comparisons round as numpy's element-wise operations do
target_compile_options(a3cqp_step PRIVATE -ffp-contract=off)
target_include_directories(a3cqp_step PRIVATE src "${PIQP_INCLUDE_DIR}"
                           "${CMEEL_PREFIX}/include" "${CMEEL_PREFIX}/include/eigen3"
                           "${CMEEL_PREFIX}/include/urdfdom_headers")
# the definitions of the pin wheel's own build (its pinocchioTargets.cmake)
target_compile_definitions(a3cqp_step PRIVATE
  PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION PINOCCHIO_WITH_URDFDOM
  PINOCCHIO_URDFDOM_HEADERS_MAJOR_VERSION=3 PINOCCHIO_URDFDOM_HEADERS_MINOR_VERSION=0
  PINOCCHIO_URDFDOM_HEADERS_PATCH_VERSION=0
  BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30 BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
  BOOST_FUSION_INVOKE_MAX_ARITY=12)
target_link_libraries(a3cqp_step PRIVATE "${CMEEL_PREFIX}/lib/libpinocchio_parsers.so"
                      "${CMEEL_PREFIX}/lib/libpinocchio_default.so")
# the module lies in site-packages beside cmeel.prefix
set_target_properties(a3cqp_step PROPERTIES INSTALL_RPATH "$ORIGIN/cmeel.prefix/lib"
                      BUILD_RPATH "${CMEEL_PREFIX}/lib")
install(TARGETS a3cqp_step LIBRARY DESTINATION .)
