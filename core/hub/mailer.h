#pragma once
// Sending invitations by e-mail through a configured SMTP server (libcurl). Without a
// server the hub returns the invitation link for the owner to pass on.

#include <string>

namespace piazza::hub {

struct SmtpOptions {
  std::string url;  // "smtp://host:port" or "smtps://host:port"; empty: no mail.
  std::string from = "piazza@localhost";
  std::string user, password;  // Optional login.
  double timeout_s = 20.0;
  bool enabled() const { return !url.empty(); }
};

// Sends a plain-text mail; returns an empty string on success, else what went wrong.
std::string SendMail(const SmtpOptions& smtp, const std::string& to, const std::string& subject,
                     const std::string& body);

}  // namespace piazza::hub
