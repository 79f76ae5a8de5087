#include "core/hub/mailer.h"

#include <curl/curl.h>

#include <algorithm>
#include <cstring>
#include <mutex>

namespace piazza::hub {
namespace {

struct Payload {
  std::string text;
  size_t offset = 0;
};

size_t ReadPayload(char* buffer, size_t size, size_t count, void* user) {
  auto* payload = static_cast<Payload*>(user);
  const size_t n = std::min(size * count, payload->text.size() - payload->offset);
  std::memcpy(buffer, payload->text.data() + payload->offset, n);
  payload->offset += n;
  return n;
}

// Header values must not carry line breaks (no header injection through a name or address).
std::string OneLine(std::string text) {
  std::replace(text.begin(), text.end(), '\r', ' ');
  std::replace(text.begin(), text.end(), '\n', ' ');
  return text;
}

// "<address>", built by appending (GCC 12 at -O3 reports a false -Wrestrict for
// `"<" + std::string&&`).
std::string Bracketed(const std::string& address) {
  std::string text = "<";
  text.append(OneLine(address));
  text.push_back('>');
  return text;
}

}  // namespace

std::string SendMail(const SmtpOptions& smtp, const std::string& to, const std::string& subject,
                     const std::string& body) {
  static std::once_flag init;
  std::call_once(init, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
  CURL* curl = curl_easy_init();
  if (!curl) return "libcurl cannot be initialised";
  Payload payload;
  payload.text = "From: " + OneLine(smtp.from) + "\r\nTo: " + OneLine(to) +
                 "\r\nSubject: " + OneLine(subject) +
                 "\r\nContent-Type: text/plain; charset=utf-8\r\n\r\n";
  for (const char c : body) {  // Bare line feeds become CRLF, as SMTP wants.
    if (c == '\n') payload.text += '\r';
    payload.text += c;
  }
  payload.text += "\r\n";
  const std::string recipient = Bracketed(to), sender = Bracketed(smtp.from);
  curl_slist* recipients = curl_slist_append(nullptr, recipient.c_str());
  curl_easy_setopt(curl, CURLOPT_URL, smtp.url.c_str());
  curl_easy_setopt(curl, CURLOPT_MAIL_FROM, sender.c_str());
  curl_easy_setopt(curl, CURLOPT_MAIL_RCPT, recipients);
  curl_easy_setopt(curl, CURLOPT_READFUNCTION, ReadPayload);
  curl_easy_setopt(curl, CURLOPT_READDATA, &payload);
  curl_easy_setopt(curl, CURLOPT_UPLOAD, 1L);
  curl_easy_setopt(curl, CURLOPT_NOSIGNAL, 1L);
  curl_easy_setopt(curl, CURLOPT_TIMEOUT_MS, static_cast<long>(smtp.timeout_s * 1000));
  if (!smtp.user.empty()) {
    curl_easy_setopt(curl, CURLOPT_USERNAME, smtp.user.c_str());
    curl_easy_setopt(curl, CURLOPT_PASSWORD, smtp.password.c_str());
    // A password only travels encrypted: STARTTLS is required (or smtps://).
    curl_easy_setopt(curl, CURLOPT_USE_SSL, static_cast<long>(CURLUSESSL_ALL));
  }
  const CURLcode result = curl_easy_perform(curl);
  curl_slist_free_all(recipients);
  curl_easy_cleanup(curl);
  return result == CURLE_OK ? std::string() : std::string(curl_easy_strerror(result));
}

}  // namespace piazza::hub
