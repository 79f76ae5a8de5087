#pragma once
// TLS for the hub: a self-signed certificate made with OpenSSL on the first start and kept
// in the data folder, and its SHA-256 fingerprint, which the hub prints so users can check
// it on their phones (and `piazza phone --fingerprint` pins it).

#include <filesystem>
#include <string>
#include <vector>

namespace piazza::net {

struct TlsFiles {
  std::filesystem::path certificate;  // PEM
  std::filesystem::path key;          // PEM, mode 0600
  std::string fingerprint;            // SHA-256 of the DER certificate, "AB:CD:..."
};

// Returns `dir`/cert.pem and key.pem, creating them when absent: an EC P-256 key and a
// certificate for CN "Piazza hub" valid ten years, with the given host names and IP
// addresses as subject alternative names. Throws std::runtime_error on failure.
TlsFiles EnsureSelfSignedCertificate(const std::filesystem::path& dir,
                                     const std::vector<std::string>& hosts);
// The SHA-256 fingerprint of a PEM certificate. Throws std::runtime_error when unreadable.
std::string CertificateFingerprint(const std::string& pem);
// The same for a DER certificate.
std::string DerFingerprint(const unsigned char* der, size_t size);
// Upper-case, colon-separated form of a fingerprint given with or without colons.
std::string NormaliseFingerprint(const std::string& text);

}  // namespace piazza::net
