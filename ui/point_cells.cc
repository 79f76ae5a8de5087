#include "ui/point_cells.h"

#include <vtkIdTypeArray.h>
#include <vtkNew.h>

#include <algorithm>

namespace piazza::ui {

vtkSmartPointer<vtkCellArray> VertexCells(vtkIdType n, vtkIdType step) {
  step = std::max<vtkIdType>(1, step);
  const vtkIdType count = (n + step - 1) / step;
  vtkNew<vtkIdTypeArray> offsets, connectivity;
  offsets->SetNumberOfValues(count + 1);
  connectivity->SetNumberOfValues(count);
  for (vtkIdType i = 0; i <= count; ++i) offsets->SetValue(i, i);
  for (vtkIdType i = 0; i < count; ++i) connectivity->SetValue(i, i * step);
  auto cells = vtkSmartPointer<vtkCellArray>::New();
  cells->SetData(offsets, connectivity);
  return cells;
}

vtkIdType InteractiveStep(vtkIdType n) {
  return std::max<vtkIdType>(1, (n + kInteractivePoints - 1) / kInteractivePoints);
}

}  // namespace piazza::ui
