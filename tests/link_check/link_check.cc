// Renders a sphere with VTK off-screen, reads the pixels into a QImage and queries a PCL
// k-d tree, in one Qt6 program. Exits 0 when the image shows the sphere and the query finds
// the right neighbour.

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <vtkActor.h>
#include <vtkNew.h>
#include <vtkPolyDataMapper.h>
#include <vtkRenderWindow.h>
#include <vtkRenderer.h>
#include <vtkSphereSource.h>
#include <vtkUnsignedCharArray.h>

#include <QApplication>
#include <QImage>

#include <cstdio>
#include <vector>

int main(int argc, char** argv) {
  QApplication application(argc, argv);

  vtkNew<vtkSphereSource> sphere;
  vtkNew<vtkPolyDataMapper> mapper;
  mapper->SetInputConnection(sphere->GetOutputPort());
  vtkNew<vtkActor> actor;
  actor->SetMapper(mapper);
  actor->GetProperty();
  vtkNew<vtkRenderer> renderer;
  renderer->AddActor(actor);
  renderer->SetBackground(0.0, 0.0, 0.0);
  vtkNew<vtkRenderWindow> window;
  window->SetOffScreenRendering(1);
  window->AddRenderer(renderer);
  window->SetSize(64, 64);
  window->Render();

  vtkNew<vtkUnsignedCharArray> pixels;
  window->GetRGBACharPixelData(0, 0, 63, 63, 1, pixels);
  QImage image(64, 64, QImage::Format_RGBA8888);
  std::copy(pixels->GetPointer(0), pixels->GetPointer(0) + 64 * 64 * 4, image.bits());
  const QColor centre = image.pixelColor(32, 32);
  const QColor corner = image.pixelColor(1, 1);
  std::printf("VTK %s renderer; centre grey %d, corner grey %d\n", window->GetRenderingBackend(),
              centre.value(), corner.value());

  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  for (int i = 0; i < 10; ++i) cloud->push_back(pcl::PointXYZ(i, 0, 0));
  pcl::KdTreeFLANN<pcl::PointXYZ> tree;
  tree.setInputCloud(cloud);
  std::vector<int> indices(1);
  std::vector<float> distances(1);
  tree.nearestKSearch(pcl::PointXYZ(6.2f, 0, 0), 1, indices, distances);
  std::printf("PCL nearest neighbour of 6.2: %d\n", indices[0]);

  const bool ok = centre.value() > 100 && corner.value() < 20 && indices[0] == 6;
  return ok ? 0 : 1;
}
