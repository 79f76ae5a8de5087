#pragma once
// Giving freed memory back to the system, and what the process holds.

#include <cstddef>

namespace piazza {

// Returns the allocator's free pages to the system (glibc's malloc_trim; nothing elsewhere).
// The engine's large transient buffers (SIFT scale spaces, adjustment problems, copies of a
// model) are allocated and freed on several threads, and the arenas of those threads keep
// the freed pages resident: a long-running hub's RSS then grows well past what it holds.
// Walks every arena: a few milliseconds per GB of heap, so call it between pieces of work
// (the hub does after each job checkpoint).
void ReleaseFreeMemory();

struct MemoryUse {
  size_t heap_in_use = 0;  // Bytes the allocator has handed out and not had back (glibc).
  size_t resident = 0;     // Resident set size in bytes (Linux); 0 where unknown.
};
// What the process holds now: the gap between the two is freed memory kept resident
// (fragmentation, arenas) plus what is not on the heap (code, stacks, mapped files).
MemoryUse CurrentMemoryUse();

}  // namespace piazza
