# What a surveyor installs: `cpack -G DEB` in the build folder (or the `package` target)
# makes piazza_<version>_<arch>.deb with the program, its web pages, the desktop entry and
# icon, the manual page (generated from --help), the system unit piazza-hub.service and its
# options file. The dependencies are Debian package names, found by dpkg-shlibdeps from the
# libraries the program links. tests/packaging/deb_install_test.sh installs it into a
# folder and streams a phone into the unit's command line.
include(GNUInstallDirs)

# The manual page, from the program's own help (packaging/make-man.sh).
set(man_page "${CMAKE_CURRENT_BINARY_DIR}/piazza.1")
add_custom_command(
  OUTPUT "${man_page}.gz"
  COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/make-man.sh" "$<TARGET_FILE:piazza>" "${man_page}"
  COMMAND gzip -9nf "${man_page}"
  DEPENDS piazza "${CMAKE_CURRENT_SOURCE_DIR}/make-man.sh"
  COMMENT "Writing the piazza(1) manual page from --help"
  VERBATIM)
add_custom_target(piazza_man ALL DEPENDS "${man_page}.gz")
install(FILES "${man_page}.gz" DESTINATION "${CMAKE_INSTALL_MANDIR}/man1")

install(FILES "${PROJECT_SOURCE_DIR}/resources/piazza.desktop"
        DESTINATION "${CMAKE_INSTALL_DATADIR}/applications")
install(FILES "${PROJECT_SOURCE_DIR}/resources/piazza.svg"
        DESTINATION "${CMAKE_INSTALL_DATADIR}/icons/hicolor/scalable/apps")
install(FILES "${PROJECT_SOURCE_DIR}/README.md" "${PROJECT_SOURCE_DIR}/docs/protocol.md"
              "${PROJECT_SOURCE_DIR}/docs/architecture.md" "${PROJECT_SOURCE_DIR}/docs/openapi.yaml"
        DESTINATION "${CMAKE_INSTALL_DATADIR}/doc/piazza")

# The hub as a system service. The package installs under /usr (Debian 12 merges /usr, so
# systemd reads /usr/lib/systemd/system); its options file is a conffile in /etc/default.
set(CPACK_PACKAGING_INSTALL_PREFIX "/usr")
set(PIAZZA_INSTALL_BINDIR "${CPACK_PACKAGING_INSTALL_PREFIX}/${CMAKE_INSTALL_BINDIR}")
configure_file(deb/piazza-hub.service.in "${CMAKE_CURRENT_BINARY_DIR}/piazza-hub.service" @ONLY)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/piazza-hub.service" DESTINATION lib/systemd/system)
install(FILES deb/piazza-hub.default DESTINATION /etc/default RENAME piazza-hub)
file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/conffiles" "/etc/default/piazza-hub\n")

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME piazza)
set(CPACK_PACKAGE_VERSION "${PROJECT_VERSION}")
set(CPACK_PACKAGE_VENDOR "Piazza")
set(CPACK_PACKAGE_CONTACT "Piazza developers <developers@piazza.invalid>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "${PROJECT_DESCRIPTION}")
set(CPACK_DEBIAN_PACKAGE_DESCRIPTION
    "Several people film a building or an object with their phones; the hub grows one\n\
 sparse model from every device and session as the frames arrive (incremental structure\n\
 from motion with local and global bundle adjustment), densifies it, aligns the cloud to a\n\
 reference survey and maps the deviations (M3C2). This package has the piazza program (the\n\
 engine's command-line tools, the desktop app and the headless hub with its web pages) and\n\
 the piazza-hub system service.")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "adduser")  # postinst makes the service's user.
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "colmap")  # The optional batch engine and peer.
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    "${CMAKE_CURRENT_SOURCE_DIR}/deb/postinst" "${CMAKE_CURRENT_SOURCE_DIR}/deb/prerm"
    "${CMAKE_CURRENT_SOURCE_DIR}/deb/postrm" "${CMAKE_CURRENT_BINARY_DIR}/conffiles")
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
set(CPACK_DEBIAN_COMPRESSION_TYPE gzip)
set(CPACK_STRIP_FILES ON)  # The build keeps its debug information; the package does not.
include(CPack)
