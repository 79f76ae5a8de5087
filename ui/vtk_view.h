#pragma once
// The project's own Qt 6 widget for VTK (Debian's QVTKOpenGLNativeWidget is built for Qt 5).
// VTK renders into an off-screen render window at the widget's size in device pixels (so
// high-DPI screens get full resolution); the frame is read back and painted by Qt. Mouse and
// wheel events are forwarded to a vtkGenericRenderWindowInteractor with VTK's trackball
// camera style, so navigation is VTK's: left drag rotates, Shift+left or middle drag pans,
// Ctrl+left spins, right drag or the wheel zooms; 'r' resets the view. A click (a left press
// and release without a drag) calls Pick().
//
// Rendering happens only when something changed (RequestRender), on the GUI thread, once per
// paint however many changes arrived in between.

#include <vtkNew.h>
#include <vtkSmartPointer.h>

#include <QImage>
#include <QWidget>

class vtkGenericRenderWindowInteractor;
class vtkInteractorStyleTrackballCamera;
class vtkRenderWindow;
class vtkRenderWindowInteractor;
class vtkRenderer;

namespace piazza::ui {

class VtkView : public QWidget {
  Q_OBJECT

 public:
  explicit VtkView(QWidget* parent = nullptr);
  ~VtkView() override;

  vtkRenderer* renderer() const;
  vtkRenderWindow* renderWindow() const;
  // The interactor the Qt events are forwarded to (for VTK widgets such as a crop box).
  vtkRenderWindowInteractor* interactor() const;
  // Marks the scene changed; the next paint renders it.
  void RequestRender();
  // Fits the camera to what is shown; the view follows the content again (see below).
  void ResetCamera();
  // True once the user moved the view (drag or wheel) since the last ResetCamera(): panes
  // then stop refitting the view to a growing model.
  bool user_moved_view() const { return user_moved_view_; }
  // Renders at `size` pixels (whatever the widget's size) and returns the frame: for
  // screenshots and the rendering tests.
  QImage RenderImage(const QSize& size);
  // Frames rendered so far (each paint after a change renders once).
  size_t renders() const { return renders_; }

 protected:
  void paintEvent(QPaintEvent* event) override;
  void resizeEvent(QResizeEvent* event) override;
  void mousePressEvent(QMouseEvent* event) override;
  void mouseReleaseEvent(QMouseEvent* event) override;
  void mouseMoveEvent(QMouseEvent* event) override;
  void wheelEvent(QWheelEvent* event) override;
  void keyPressEvent(QKeyEvent* event) override;
  // A click at (x, y), VTK display coordinates (device pixels, origin bottom left).
  virtual void Pick(int x, int y);
  // Called when a drag starts and ends: panes draw a lighter level of detail meanwhile.
  virtual void SetInteracting(bool /*interacting*/) {}

 private:
  QImage RenderAt(int width, int height);
  void Forward(QMouseEvent* event, unsigned long vtk_event);
  QPoint ToDevice(const QPointF& position) const;

  vtkNew<vtkRenderer> renderer_;
  vtkNew<vtkRenderWindow> window_;
  vtkNew<vtkGenericRenderWindowInteractor> interactor_;
  vtkNew<vtkInteractorStyleTrackballCamera> style_;
  QImage frame_;
  bool dirty_ = true;
  size_t renders_ = 0;
  QPoint press_position_;
  bool dragged_ = false;
  int buttons_down_ = 0;
  bool user_moved_view_ = false;
};

}  // namespace piazza::ui
