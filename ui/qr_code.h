#pragma once
// QR codes (libqrencode) for phones to join the hub: the image shown next to the hub's URL.

#include <QImage>
#include <QString>

namespace piazza::ui {

// The QR code of `text` (byte mode, error correction M), `module_pixels` per module with a
// four-module quiet zone. Throws std::runtime_error when the text cannot be encoded.
QImage MakeQrCode(const QString& text, int module_pixels = 6);

// What a phone scans: the hub's URL with the job and, over TLS, the certificate fingerprint,
// e.g. "http://192.168.1.10:8080/join?job=survey&fingerprint=AB:CD:...".
QString JoinLink(const QString& hub_url, const QString& job, const QString& fingerprint);

}  // namespace piazza::ui
