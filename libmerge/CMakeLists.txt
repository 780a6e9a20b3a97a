# libmerge: the algorithm layer (bank, Core Space, operators, interface) and the compiler.
# version.h carries the commit at build time (cmake/WriteVersionHeader.cmake), checked on every build.
set(PWMERGE_VERSION_HEADER ${CMAKE_CURRENT_BINARY_DIR}/generated/pwmerge/version.h)
set(_version_args -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DINPUT=${CMAKE_CURRENT_SOURCE_DIR}/include/pwmerge/version.h.in
    -DOUTPUT=${PWMERGE_VERSION_HEADER} -DPROJECT_VERSION=${PROJECT_VERSION} -P ${PROJECT_SOURCE_DIR}/cmake/WriteVersionHeader.cmake)
execute_process(COMMAND ${CMAKE_COMMAND} ${_version_args})  # present before the first build
add_custom_target(pwmerge_version_header COMMAND ${CMAKE_COMMAND} ${_version_args} BYPRODUCTS ${PWMERGE_VERSION_HEADER}
                  COMMENT "Checking the commit recorded in version.h")

add_library(pwmerge_merge
  src/bank.cpp
  src/core_space.cpp
  src/tall_basis.cpp
  src/lapack_svd.cpp
  src/knots_space.cpp
  src/operators.cpp
  src/methods.cpp
  src/nonlinear_operators.cpp
  src/magnitude_order.cpp
  src/magnitude_prune.cpp
  src/consensus.cpp
  src/dare.cpp
  src/breadcrumbs.cpp
  src/della.cpp
  src/cart.cpp
  src/model_stock.cpp
  src/nuslerp.cpp
  src/slerp.cpp
  src/sparse_matrix.cpp
  src/sparse_ties.cpp
  src/static_merge.cpp
  src/interface.cpp
  src/compiler.cpp
  src/concatenated_adapter.cpp
  src/manifest.cpp
  src/proxies.cpp
  src/model_card.cpp
  src/module_overrides.cpp
  src/output_plan.cpp
  src/interface_proof.cpp
  src/fold.cpp
  src/gemm.cpp
  src/verify.cpp
  src/recompute.cpp
  src/router.cpp
  src/score_products.cpp
  src/synth.cpp
  src/synth_calib.cpp
  src/synth_metadata.cpp
  src/ssr.cpp
  src/ssr_calibration.cpp)
add_library(pwmerge::merge ALIAS pwmerge_merge)
# Loops compiled for several instruction sets (target_clones) must give one result: no fused
# multiply-add where the source has a multiply and an add.
set_source_files_properties(src/consensus.cpp src/magnitude_order.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
add_dependencies(pwmerge_merge pwmerge_version_header)
set_target_properties(pwmerge_merge PROPERTIES EXPORT_NAME merge)
target_include_directories(pwmerge_merge PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/generated>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(pwmerge_merge
  PUBLIC pwmerge::formats Eigen3::Eigen
  PRIVATE $<BUILD_INTERFACE:pwmerge_flags> Threads::Threads SuiteSparse::CXSparse
  PUBLIC PWMERGE::OpenBLAS)
target_compile_features(pwmerge_merge PUBLIC cxx_std_20)
target_compile_definitions(pwmerge_merge PUBLIC EIGEN_MPL2_ONLY EIGEN_USE_BLAS)
