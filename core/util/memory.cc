#include "core/util/memory.h"

#include <fstream>

#include <unistd.h>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace piazza {

void ReleaseFreeMemory() {
#if defined(__GLIBC__)
  malloc_trim(0);
#endif
}

MemoryUse CurrentMemoryUse() {
  MemoryUse use;
#if defined(__GLIBC__)
  const struct mallinfo2 info = mallinfo2();  // Walks every arena, as malloc_trim does.
  use.heap_in_use = info.uordblks + info.hblkhd;
#endif
  std::ifstream statm("/proc/self/statm");  // Pages: total, resident, ...
  size_t total = 0, resident = 0;
  if (statm >> total >> resident) {
    use.resident = resident * static_cast<size_t>(sysconf(_SC_PAGESIZE));
  }
  return use;
}

}  // namespace piazza
