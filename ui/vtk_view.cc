#include "ui/vtk_view.h"

#include <vtkCamera.h>
#include <vtkCommand.h>
#include <vtkGenericRenderWindowInteractor.h>
#include <vtkInteractorStyleTrackballCamera.h>
#include <vtkRenderWindow.h>
#include <vtkRenderer.h>
#include <vtkUnsignedCharArray.h>

#include <QKeyEvent>
#include <QMouseEvent>
#include <QPainter>
#include <QWheelEvent>

#include <algorithm>
#include <cmath>
#include <cstring>

namespace piazza::ui {

VtkView::VtkView(QWidget* parent) : QWidget(parent) {
  setAttribute(Qt::WA_OpaquePaintEvent);
  setFocusPolicy(Qt::StrongFocus);
  setMinimumSize(160, 120);
  renderer_->SetBackground(0.11, 0.12, 0.14);
  renderer_->SetBackground2(0.22, 0.24, 0.28);
  renderer_->GradientBackgroundOn();
  window_->SetOffScreenRendering(1);
  window_->SetMultiSamples(0);  // The same pixels on every run, for the rendering tests.
  window_->AddRenderer(renderer_);
  window_->SetSize(std::max(1, width()), std::max(1, height()));
  // The interactor never renders by itself: the widget renders once per paint.
  interactor_->EnableRenderOff();
  interactor_->SetRenderWindow(window_);
  interactor_->SetInteractorStyle(style_);
  interactor_->Initialize();
}

VtkView::~VtkView() {
  interactor_->SetInteractorStyle(nullptr);
  window_->Finalize();
}

vtkRenderer* VtkView::renderer() const { return renderer_.Get(); }
vtkRenderWindow* VtkView::renderWindow() const { return window_.Get(); }
vtkRenderWindowInteractor* VtkView::interactor() const { return interactor_.Get(); }

void VtkView::RequestRender() {
  dirty_ = true;
  update();
}

void VtkView::ResetCamera() {
  user_moved_view_ = false;
  renderer_->ResetCamera();
  renderer_->ResetCameraClippingRange();
  RequestRender();
}

QImage VtkView::RenderAt(int width, int height) {
  width = std::max(1, width);
  height = std::max(1, height);
  window_->SetSize(width, height);
  interactor_->SetSize(width, height);
  renderer_->ResetCameraClippingRange();
  window_->Render();
  ++renders_;
  vtkNew<vtkUnsignedCharArray> pixels;
  window_->GetRGBACharPixelData(0, 0, width - 1, height - 1, 1, pixels);
  QImage image(width, height, QImage::Format_RGBA8888);
  const auto* source = pixels->GetPointer(0);
  // OpenGL rows run bottom to top.
  for (int row = 0; row < height; ++row) {
    std::memcpy(image.scanLine(height - 1 - row), source + static_cast<size_t>(row) * width * 4,
                static_cast<size_t>(width) * 4);
  }
  return image.convertToFormat(QImage::Format_RGB32);
}

QImage VtkView::RenderImage(const QSize& size) {
  QImage image = RenderAt(size.width(), size.height());
  // Back to the widget's own size, so events and picks use it until the next paint.
  const qreal ratio = devicePixelRatioF();
  const int w = std::max(1, static_cast<int>(std::lround(width() * ratio)));
  const int h = std::max(1, static_cast<int>(std::lround(height() * ratio)));
  window_->SetSize(w, h);
  interactor_->SetSize(w, h);
  RequestRender();
  return image;
}

void VtkView::paintEvent(QPaintEvent* /*event*/) {
  const qreal ratio = devicePixelRatioF();
  const int w = static_cast<int>(std::lround(width() * ratio));
  const int h = static_cast<int>(std::lround(height() * ratio));
  if (dirty_ || frame_.width() != w || frame_.height() != h) {
    frame_ = RenderAt(w, h);
    frame_.setDevicePixelRatio(ratio);
    dirty_ = false;
  }
  QPainter painter(this);
  painter.drawImage(QPointF(0, 0), frame_);
}

void VtkView::resizeEvent(QResizeEvent* event) {
  QWidget::resizeEvent(event);
  RequestRender();
}

QPoint VtkView::ToDevice(const QPointF& position) const {
  const qreal ratio = devicePixelRatioF();
  return {static_cast<int>(std::lround(position.x() * ratio)),
          static_cast<int>(std::lround(position.y() * ratio))};
}

void VtkView::Forward(QMouseEvent* event, unsigned long vtk_event) {
  const QPoint device = ToDevice(event->position());
  interactor_->SetEventInformationFlipY(device.x(), device.y(),
                                        (event->modifiers() & Qt::ControlModifier) ? 1 : 0,
                                        (event->modifiers() & Qt::ShiftModifier) ? 1 : 0);
  interactor_->InvokeEvent(vtk_event, nullptr);
  RequestRender();
}

void VtkView::mousePressEvent(QMouseEvent* event) {
  if (buttons_down_++ == 0) SetInteracting(true);
  switch (event->button()) {
    case Qt::LeftButton:
      press_position_ = event->position().toPoint();
      dragged_ = false;
      Forward(event, vtkCommand::LeftButtonPressEvent);
      break;
    case Qt::MiddleButton:
      Forward(event, vtkCommand::MiddleButtonPressEvent);
      break;
    case Qt::RightButton:
      Forward(event, vtkCommand::RightButtonPressEvent);
      break;
    default:
      break;
  }
}

void VtkView::mouseReleaseEvent(QMouseEvent* event) {
  switch (event->button()) {
    case Qt::LeftButton:
      Forward(event, vtkCommand::LeftButtonReleaseEvent);
      break;
    case Qt::MiddleButton:
      Forward(event, vtkCommand::MiddleButtonReleaseEvent);
      break;
    case Qt::RightButton:
      Forward(event, vtkCommand::RightButtonReleaseEvent);
      break;
    default:
      break;
  }
  // The full detail is back before a pick, so the pick sees what a still view shows.
  if (buttons_down_ > 0 && --buttons_down_ == 0) {
    SetInteracting(false);
    RequestRender();
  }
  if (event->button() == Qt::LeftButton && !dragged_) {
    const QPoint device = ToDevice(event->position());
    const qreal ratio = devicePixelRatioF();
    Pick(device.x(), static_cast<int>(std::lround(height() * ratio)) - device.y() - 1);
  }
}

void VtkView::mouseMoveEvent(QMouseEvent* event) {
  if (buttons_down_ > 0 && (event->position().toPoint() - press_position_).manhattanLength() > 3) {
    dragged_ = true;
    user_moved_view_ = true;
  }
  Forward(event, vtkCommand::MouseMoveEvent);
}

void VtkView::wheelEvent(QWheelEvent* event) {
  const QPoint device = ToDevice(event->position());
  interactor_->SetEventInformationFlipY(device.x(), device.y(),
                                        (event->modifiers() & Qt::ControlModifier) ? 1 : 0,
                                        (event->modifiers() & Qt::ShiftModifier) ? 1 : 0);
  const int delta = event->angleDelta().y();
  if (delta != 0) {
    user_moved_view_ = true;
    interactor_->InvokeEvent(
        delta > 0 ? vtkCommand::MouseWheelForwardEvent : vtkCommand::MouseWheelBackwardEvent,
        nullptr);
    RequestRender();
  }
  event->accept();
}

void VtkView::keyPressEvent(QKeyEvent* event) {
  if (event->key() == Qt::Key_R) {
    ResetCamera();
    return;
  }
  QWidget::keyPressEvent(event);
}

void VtkView::Pick(int /*x*/, int /*y*/) {}

}  // namespace piazza::ui
