#pragma once
// Vertex cells for point clouds drawn by VTK: one vertex per point, or per `step`-th point
// for the level of detail drawn while the user drags (CPU rendering with a million points
// is too slow for smooth navigation; a quarter of a million is not).

#include <vtkCellArray.h>
#include <vtkSmartPointer.h>

namespace piazza::ui {

// Points drawn while dragging, at most.
constexpr vtkIdType kInteractivePoints = 250000;

// Cells 0, step, 2 step, ... below n.
vtkSmartPointer<vtkCellArray> VertexCells(vtkIdType n, vtkIdType step = 1);
// The step that keeps at most kInteractivePoints of n points.
vtkIdType InteractiveStep(vtkIdType n);

}  // namespace piazza::ui
