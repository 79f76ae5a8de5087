#pragma once
// Giving freed memory back to the system.

namespace piazza {

// Returns the allocator's free pages to the system (glibc's malloc_trim; nothing elsewhere).
// The engine's large transient buffers (SIFT scale spaces, adjustment problems, copies of a
// model) are allocated and freed on several threads, and the arenas of those threads keep
// the freed pages resident: a long-running hub's RSS then grows well past what it holds.
// Walks every arena: a few milliseconds per GB of heap, so call it between pieces of work
// (the hub does after each job checkpoint).
void ReleaseFreeMemory();

}  // namespace piazza
