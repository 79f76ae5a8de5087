find_package(PkgConfig REQUIRED)
pkg_check_modules(SQLITE3 REQUIRED IMPORTED_TARGET sqlite3)
pkg_check_modules(SODIUM REQUIRED IMPORTED_TARGET libsodium)
find_package(CURL REQUIRED)  # SMTP for invitations

piazza_add_library(piazza_hub
  SOURCES
    dense_job.cc
    events.cc
    export.cc
    hub.cc
    inspection_job.cc
    job_runtime.cc
    mailer.cc
    model_versions.cc
    sqlite.cc
    store.cc
  PUBLIC
    piazza_dense
    piazza_sfm
    piazza_scene
    piazza_util
    nlohmann_json::nlohmann_json
  PRIVATE
    piazza_compare
    PkgConfig::SQLITE3
    PkgConfig::SODIUM
    CURL::libcurl
    piazza_image
)
