# install(EXPORT) + a build-tree export, so both find_package(bfa CONFIG) after install and
# use from a build tree work.
include(CMakePackageConfigHelpers)

install(TARGETS bfa EXPORT bfaTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
# The pictures in an export set of their own: the package's config loads them only where
# their dependencies (libpng, Cairo through pkg-config) are found, so a user of the core
# library needs neither.
# A build without the pictures (BFA_VIZ) installs no bfaVizTargets.cmake; the package's
# config then reports the component missing.
if(TARGET bfa_viz)
  install(TARGETS bfa_viz EXPORT bfaVizTargets
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
    RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
    INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
endif()
install(DIRECTORY include/bfa DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
if(TARGET bfa_cli)
  install(TARGETS bfa_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()

set(BFA_CONFIG_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/bfa)
configure_package_config_file(cmake/bfaConfig.cmake.in
  ${PROJECT_BINARY_DIR}/bfaConfig.cmake
  INSTALL_DESTINATION ${BFA_CONFIG_DIR})
write_basic_package_version_file(${PROJECT_BINARY_DIR}/bfaConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(EXPORT bfaTargets NAMESPACE bfa:: DESTINATION ${BFA_CONFIG_DIR})
if(TARGET bfa_viz)
  install(EXPORT bfaVizTargets NAMESPACE bfa:: DESTINATION ${BFA_CONFIG_DIR})
endif()
install(FILES ${PROJECT_BINARY_DIR}/bfaConfig.cmake ${PROJECT_BINARY_DIR}/bfaConfigVersion.cmake
  DESTINATION ${BFA_CONFIG_DIR})
export(EXPORT bfaTargets NAMESPACE bfa:: FILE ${PROJECT_BINARY_DIR}/bfaTargets.cmake)
if(TARGET bfa_viz)
  export(EXPORT bfaVizTargets NAMESPACE bfa:: FILE ${PROJECT_BINARY_DIR}/bfaVizTargets.cmake)
endif()
