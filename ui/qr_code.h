#pragma once
// QR codes (libqrencode) for phones to join the hub: the image shown next to the hub's URL.

#include <QImage>
#include <QString>

namespace piazza::ui {

// The QR code of `text` (byte mode, error correction M), `module_pixels` per module with a
// four-module quiet zone. Throws std::runtime_error when the text cannot be encoded.
QImage MakeQrCode(const QString& text, int module_pixels = 6);

// What a phone scans: the hub's URL and a join link's path (Hub::CreateJoinLink), with the
// certificate fingerprint over TLS, e.g.
// "https://192.168.1.10:8080/capture?job=3&fp=AB%3ACD...#code=...". No path: the bare
// capture page, where the phone logs in.
QString JoinLink(const QString& hub_url, const QString& path, const QString& fingerprint);

}  // namespace piazza::ui
