#pragma once
// Invariant checks that throw with file:line. Expected failures (bad user input, a solver
// that did not converge) are values, not checks: use these for broken invariants and for
// argument contracts at module boundaries.

#include <sstream>
#include <stdexcept>
#include <string>

namespace piazza {

// Thrown by PZ_CHECK and friends. what() reads "file.cc:42: check failed: a < b (message)".
class CheckError : public std::logic_error {
 public:
  using std::logic_error::logic_error;
};

namespace internal {

// Collects the message of a failed check and throws CheckError when it goes out of scope.
class CheckFailure {
 public:
  CheckFailure(const char* file, int line, const char* condition);
  CheckFailure(const CheckFailure&) = delete;
  CheckFailure& operator=(const CheckFailure&) = delete;
  [[noreturn]] ~CheckFailure() noexcept(false);

  template <typename T>
  CheckFailure& operator<<(const T& value) {
    message_ << value;
    return *this;
  }

 private:
  std::ostringstream message_;
};

}  // namespace internal
}  // namespace piazza

#define PZ_CHECK(condition) \
  if (condition) {          \
  } else                    \
    ::piazza::internal::CheckFailure(__FILE__, __LINE__, #condition)

#define PZ_CHECK_OP(a, op, b) PZ_CHECK((a)op(b)) << "(" << (a) << " " #op " " << (b) << ") "
#define PZ_CHECK_EQ(a, b) PZ_CHECK_OP(a, ==, b)
#define PZ_CHECK_NE(a, b) PZ_CHECK_OP(a, !=, b)
#define PZ_CHECK_LT(a, b) PZ_CHECK_OP(a, <, b)
#define PZ_CHECK_LE(a, b) PZ_CHECK_OP(a, <=, b)
#define PZ_CHECK_GT(a, b) PZ_CHECK_OP(a, >, b)
#define PZ_CHECK_GE(a, b) PZ_CHECK_OP(a, >=, b)
