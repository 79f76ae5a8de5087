# The hub's web pages (resources/web): npm packages pinned by package-lock.json are installed
# into the build tree (npm ci) and bundled with esbuild into app/web next to the piazza
# program, which serves them (net/web_pages.h). Installed to share/piazza/web.
find_program(PIAZZA_NPM npm)
find_program(PIAZZA_NODE node)
if(NOT PIAZZA_NPM OR NOT PIAZZA_NODE)
  message(FATAL_ERROR "The web pages need node and npm (packaging/install-deps.sh installs "
                      "them), or configure with -DPIAZZA_WEB=OFF")
endif()

set(web_source "${CMAKE_CURRENT_SOURCE_DIR}/web")
set(web_packages "${CMAKE_BINARY_DIR}/web-packages")
set(web_output "${CMAKE_BINARY_DIR}/app/web")
set(web_inputs
  ${web_source}/build.mjs
  ${web_source}/capture.html
  ${web_source}/viewer.html
  ${web_source}/style.css
  ${web_source}/src/api.js
  ${web_source}/src/capture.js
  ${web_source}/src/model.js
  ${web_source}/src/selector-worker.js
  ${web_source}/src/upload-queue.js
  ${web_source}/src/view3d.js
  ${web_source}/src/viewer.js
)

add_custom_command(
  OUTPUT ${web_packages}/node_modules/.package-lock.json
  COMMAND ${CMAKE_COMMAND} -E make_directory ${web_packages}
  COMMAND ${CMAKE_COMMAND} -E copy ${web_source}/package.json ${web_source}/package-lock.json
          ${web_packages}
  COMMAND ${PIAZZA_NPM} ci --no-audit --no-fund --ignore-scripts --loglevel=error
  WORKING_DIRECTORY ${web_packages}
  DEPENDS ${web_source}/package.json ${web_source}/package-lock.json
  COMMENT "npm ci: the web pages' packages, as package-lock.json pins them"
  VERBATIM)

add_custom_command(
  OUTPUT ${web_output}/capture.html ${web_output}/viewer.html ${web_output}/assets/capture.js
         ${web_output}/assets/viewer.js ${web_output}/assets/opencv.js
  # From the packages' folder, where Node resolves esbuild.
  COMMAND ${CMAKE_COMMAND} -E copy ${web_source}/build.mjs ${web_packages}/build.mjs
  COMMAND ${PIAZZA_NODE} ${web_packages}/build.mjs ${web_source} ${web_packages}/node_modules
          ${web_output}
  WORKING_DIRECTORY ${web_packages}
  DEPENDS ${web_inputs} ${web_packages}/node_modules/.package-lock.json
  COMMENT "Bundling the web pages"
  VERBATIM)

add_custom_target(piazza_web ALL DEPENDS ${web_output}/capture.html ${web_output}/assets/capture.js)
install(DIRECTORY ${web_output}/ DESTINATION share/piazza/web)
