#include "ui/qr_code.h"

#include <qrencode.h>

#include <QPainter>
#include <QUrlQuery>

#include <memory>
#include <stdexcept>

namespace piazza::ui {

QImage MakeQrCode(const QString& text, int module_pixels) {
  const QByteArray bytes = text.toUtf8();
  std::unique_ptr<QRcode, decltype(&QRcode_free)> code(
      QRcode_encodeData(static_cast<int>(bytes.size()),
                        reinterpret_cast<const unsigned char*>(bytes.constData()), 0, QR_ECLEVEL_M),
      &QRcode_free);
  if (!code) throw std::runtime_error("cannot encode a QR code of " + bytes.toStdString());
  const int quiet = 4;
  const int side = (code->width + 2 * quiet) * module_pixels;
  QImage image(side, side, QImage::Format_RGB32);
  image.fill(Qt::white);
  QPainter painter(&image);
  for (int y = 0; y < code->width; ++y) {
    for (int x = 0; x < code->width; ++x) {
      if (code->data[y * code->width + x] & 1) {  // Bit 0: dark module.
        painter.fillRect((x + quiet) * module_pixels, (y + quiet) * module_pixels, module_pixels,
                         module_pixels, Qt::black);
      }
    }
  }
  return image;
}

QString JoinLink(const QString& hub_url, const QString& path, const QString& fingerprint) {
  if (path.isEmpty()) return hub_url + "/capture";
  QString link = hub_url + path;
  if (!fingerprint.isEmpty()) {
    // Before the fragment, so the page can show the fingerprint to compare.
    const qsizetype hash = link.indexOf('#');
    const QString query = (link.left(hash).contains('?') ? "&fp=" : "?fp=") +
                          QString::fromLatin1(QUrl::toPercentEncoding(fingerprint));
    link.insert(hash < 0 ? link.size() : hash, query);
  }
  return link;
}

}  // namespace piazza::ui
