#pragma once
// Errors the hub answers to a client: each kind maps to one HTTP status in net/. The
// message says what is wrong in words a user can act on.

#include <stdexcept>
#include <string>

namespace piazza::hub {

enum class ErrorKind {
  kBadRequest,       // 400: malformed or missing input.
  kUnauthorized,     // 401: no valid token, or a wrong password.
  kForbidden,        // 403: a job the user may not see, or an action only the owner may take.
  kNotFound,         // 404
  kConflict,         // 409: a name taken, a frame id reused for different content.
  kTooLarge,         // 413
  kUnprocessable,    // 422: well-formed but unusable, e.g. a file that is not an image.
  kTooManyRequests,  // 429: e.g. logins after repeated wrong passwords.
};

class HubError : public std::runtime_error {
 public:
  HubError(ErrorKind kind, const std::string& message) : std::runtime_error(message), kind_(kind) {}
  ErrorKind kind() const { return kind_; }

 private:
  ErrorKind kind_;
};

}  // namespace piazza::hub
