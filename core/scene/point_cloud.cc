#include "core/scene/point_cloud.h"

#include "core/util/check.h"

namespace piazza {

const ScalarField* PointCloud::FindField(const std::string& name) const {
  for (const ScalarField& field : fields) {
    if (field.name == name) return &field;
  }
  return nullptr;
}

ScalarField& PointCloud::AddField(const std::string& name, double fill) {
  for (ScalarField& field : fields) {
    if (field.name == name) return field;
  }
  fields.push_back({name, std::vector<double>(points.size(), fill)});
  return fields.back();
}

void PointCloud::CheckConsistent() const {
  PZ_CHECK(normals.empty() || normals.size() == points.size()) << "normals";
  PZ_CHECK(colors.empty() || colors.size() == points.size()) << "colors";
  PZ_CHECK(colors16.empty() || colors16.size() == points.size()) << "colors16";
  for (const ScalarField& field : fields) {
    PZ_CHECK_EQ(field.values.size(), points.size()) << "field " << field.name;
  }
}

}  // namespace piazza
