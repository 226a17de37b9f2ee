# Finds what bfa needs. Every dependency is a Debian package (see scripts/install-deps.sh);
# nothing is vendored or downloaded.
include(GNUInstallDirs)

if(NOT TARGET Eigen3::Eigen)
  # A plain find_package(Eigen3 3.4) rejects Eigen 5, whose version file is strict about
  # the major number: ask for any version and check it by hand.
  find_package(Eigen3 REQUIRED NO_MODULE)
  if(DEFINED Eigen3_VERSION AND Eigen3_VERSION VERSION_LESS 3.4)
    message(FATAL_ERROR "bfa needs Eigen >= 3.4, found ${Eigen3_VERSION}")
  endif()
endif()

find_package(Threads REQUIRED)

if(NOT TARGET nlohmann_json::nlohmann_json)
  find_package(nlohmann_json 3.9 REQUIRED)
endif()

# The pictures' libraries (bfa::viz only): libpng, and Cairo (Debian: libcairo2-dev),
# which has no CMake package of its own, through pkg-config. BFA_USE_VIZ: whether bfa::viz,
# `bfa viz`, the demo's pictures and bfa.viz are built (BFA_VIZ AUTO, ON or OFF); the core
# library, the CLI's other commands and the Python module build either way.
set(BFA_USE_VIZ OFF)
if(BFA_VIZ STREQUAL "AUTO")
  if(NOT TARGET PNG::PNG)
    find_package(PNG QUIET)
  endif()
  if(NOT TARGET PkgConfig::BFA_CAIRO)
    find_package(PkgConfig QUIET)
    if(PkgConfig_FOUND)
      pkg_check_modules(BFA_CAIRO QUIET IMPORTED_TARGET GLOBAL cairo>=1.14)
    endif()
  endif()
  if(TARGET PNG::PNG AND TARGET PkgConfig::BFA_CAIRO)
    set(BFA_USE_VIZ ON)
  endif()
elseif(BFA_VIZ)
  if(NOT TARGET PNG::PNG)
    find_package(PNG)
  endif()
  if(NOT TARGET PkgConfig::BFA_CAIRO)
    find_package(PkgConfig)
    if(PkgConfig_FOUND)
      pkg_check_modules(BFA_CAIRO IMPORTED_TARGET GLOBAL cairo>=1.14)
    endif()
  endif()
  if(NOT TARGET PNG::PNG OR NOT TARGET PkgConfig::BFA_CAIRO)
    message(FATAL_ERROR "BFA_VIZ=ON but libpng or Cairo (through pkg-config) is not found "
                        "(Debian: libpng-dev libcairo2-dev pkg-config); BFA_VIZ=AUTO builds "
                        "without the pictures")
  endif()
  set(BFA_USE_VIZ ON)
endif()
if(BFA_USE_VIZ)
  message(STATUS "bfa: pictures on (bfa::viz; libpng and Cairo; BFA_VIZ=${BFA_VIZ})")
elseif(BFA_VIZ STREQUAL "AUTO")
  message(STATUS "bfa: pictures off: libpng or Cairo not found (Debian: libpng-dev "
                 "libcairo2-dev); no bfa::viz, and `bfa viz` and bfa.viz say so")
else()
  message(STATUS "bfa: pictures off (BFA_VIZ=${BFA_VIZ}); no bfa::viz, and `bfa viz` and "
                 "bfa.viz say so")
endif()

# BFA_USE_BLAS: whether the head GEMMs go to OpenBLAS (BFA_WITH_BLAS AUTO, ON or OFF).
set(BFA_USE_BLAS OFF)
if(NOT BFA_WITH_BLAS STREQUAL "OFF" AND BFA_WITH_BLAS)
  if(NOT TARGET BLAS::BLAS)
    set(BLA_VENDOR OpenBLAS)
    if(BFA_WITH_BLAS STREQUAL "AUTO")
      find_package(BLAS QUIET)
    else()
      find_package(BLAS REQUIRED)
    endif()
  endif()
  if(TARGET BLAS::BLAS)
    include(CheckIncludeFileCXX)
    check_include_file_cxx(cblas.h BFA_HAVE_CBLAS_H)
    if(BFA_HAVE_CBLAS_H)
      set(BFA_USE_BLAS ON)
    elseif(NOT BFA_WITH_BLAS STREQUAL "AUTO")
      message(FATAL_ERROR "BFA_WITH_BLAS=ON but cblas.h is not found (Debian: libopenblas-dev)")
    endif()
  endif()
endif()
if(BFA_USE_BLAS)
  message(STATUS "bfa: head GEMMs on OpenBLAS (BFA_WITH_BLAS=${BFA_WITH_BLAS})")
else()
  message(STATUS "bfa: head GEMMs on Eigen's kernel (BFA_WITH_BLAS=${BFA_WITH_BLAS})")
endif()
