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

if(NOT TARGET PNG::PNG)
  find_package(PNG REQUIRED)
endif()

if(BFA_WITH_BLAS AND NOT TARGET BLAS::BLAS)
  set(BLA_VENDOR OpenBLAS)
  find_package(BLAS REQUIRED)
endif()
