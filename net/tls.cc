#include "net/tls.h"

#include <openssl/evp.h>
#include <openssl/pem.h>
#include <openssl/rand.h>
#include <openssl/x509.h>
#include <openssl/x509v3.h>

#include <cctype>
#include <cstdio>
#include <memory>
#include <stdexcept>

#include "core/util/file.h"

namespace piazza::net {
namespace {

template <typename T, void (*Free)(T*)>
struct Deleter {
  void operator()(T* p) const { Free(p); }
};
using KeyPtr = std::unique_ptr<EVP_PKEY, Deleter<EVP_PKEY, EVP_PKEY_free>>;
using CertPtr = std::unique_ptr<X509, Deleter<X509, X509_free>>;
using BioPtr = std::unique_ptr<BIO, Deleter<BIO, BIO_free_all>>;
using ExtPtr = std::unique_ptr<X509_EXTENSION, Deleter<X509_EXTENSION, X509_EXTENSION_free>>;

[[noreturn]] void Fail(const std::string& what) {
  throw std::runtime_error("TLS certificate: " + what);
}

std::string BioText(BIO* bio) {
  char* data = nullptr;
  const long size = BIO_get_mem_data(bio, &data);
  return std::string(data, static_cast<size_t>(size));
}

bool IsIpAddress(const std::string& host) {
  return !host.empty() && host.find_first_not_of("0123456789.:abcdefABCDEF") == std::string::npos &&
         host.find_first_of(".:") != std::string::npos;
}

}  // namespace

std::string DerFingerprint(const unsigned char* der, size_t size) {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int length = 0;
  if (!EVP_Digest(der, size, digest, &length, EVP_sha256(), nullptr)) Fail("cannot hash");
  std::string text;
  char byte[4];
  for (unsigned int i = 0; i < length; ++i) {
    std::snprintf(byte, sizeof byte, i ? ":%02X" : "%02X", digest[i]);
    text += byte;
  }
  return text;
}

std::string CertificateFingerprint(const std::string& pem) {
  BioPtr bio(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())));
  CertPtr cert(PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr));
  if (!cert) Fail("not a PEM certificate");
  unsigned char* der = nullptr;
  const int size = i2d_X509(cert.get(), &der);
  if (size <= 0) Fail("cannot encode");
  const std::string fingerprint = DerFingerprint(der, static_cast<size_t>(size));
  OPENSSL_free(der);
  return fingerprint;
}

std::string NormaliseFingerprint(const std::string& text) {
  std::string hex;
  for (const char c : text) {
    if (std::isxdigit(static_cast<unsigned char>(c))) {
      hex.push_back(static_cast<char>(std::toupper(static_cast<unsigned char>(c))));
    }
  }
  std::string out;
  for (size_t i = 0; i < hex.size(); i += 2) {
    if (i) out.push_back(':');
    out += hex.substr(i, 2);
  }
  return out;
}

TlsFiles EnsureSelfSignedCertificate(const std::filesystem::path& dir,
                                     const std::vector<std::string>& hosts) {
  TlsFiles files{dir / "cert.pem", dir / "key.pem", ""};
  if (std::filesystem::exists(files.certificate) && std::filesystem::exists(files.key)) {
    files.fingerprint = CertificateFingerprint(ReadFileToString(files.certificate));
    return files;
  }
  EnsureDirectory(dir);
  KeyPtr key(EVP_EC_gen("P-256"));
  if (!key) Fail("cannot generate a key");
  CertPtr cert(X509_new());
  X509_set_version(cert.get(), 2);
  unsigned char serial[16];
  RAND_bytes(serial, sizeof serial);
  serial[0] &= 0x7f;
  BIGNUM* number = BN_bin2bn(serial, sizeof serial, nullptr);
  BN_to_ASN1_INTEGER(number, X509_get_serialNumber(cert.get()));
  BN_free(number);
  X509_gmtime_adj(X509_getm_notBefore(cert.get()), -3600);
  X509_gmtime_adj(X509_getm_notAfter(cert.get()), 10L * 365 * 24 * 3600);
  X509_set_pubkey(cert.get(), key.get());
  X509_NAME* name = X509_get_subject_name(cert.get());
  X509_NAME_add_entry_by_txt(name, "CN", MBSTRING_ASC,
                             reinterpret_cast<const unsigned char*>("Piazza hub"), -1, -1, 0);
  X509_NAME_add_entry_by_txt(name, "O", MBSTRING_ASC,
                             reinterpret_cast<const unsigned char*>("Piazza"), -1, -1, 0);
  X509_set_issuer_name(cert.get(), name);
  std::string alt_names;
  for (const std::string& host : hosts) {
    if (host.empty() || host == "0.0.0.0" || host == "::") continue;
    alt_names +=
        (alt_names.empty() ? "" : ",") + std::string(IsIpAddress(host) ? "IP:" : "DNS:") + host;
  }
  if (!alt_names.empty()) {
    X509V3_CTX context;
    X509V3_set_ctx_nodb(&context);
    X509V3_set_ctx(&context, cert.get(), cert.get(), nullptr, nullptr, 0);
    ExtPtr extension(
        X509V3_EXT_conf_nid(nullptr, &context, NID_subject_alt_name, alt_names.c_str()));
    if (!extension) Fail("bad subject alternative names: " + alt_names);
    X509_add_ext(cert.get(), extension.get(), -1);
  }
  if (!X509_sign(cert.get(), key.get(), EVP_sha256())) Fail("cannot sign");

  BioPtr key_bio(BIO_new(BIO_s_mem()));
  BioPtr cert_bio(BIO_new(BIO_s_mem()));
  if (!PEM_write_bio_PrivateKey(key_bio.get(), key.get(), nullptr, nullptr, 0, nullptr, nullptr) ||
      !PEM_write_bio_X509(cert_bio.get(), cert.get())) {
    Fail("cannot encode");
  }
  WriteFileAtomic(files.key, BioText(key_bio.get()), 0600);
  WriteFileAtomic(files.certificate, BioText(cert_bio.get()));
  files.fingerprint = CertificateFingerprint(BioText(cert_bio.get()));
  return files;
}

}  // namespace piazza::net
