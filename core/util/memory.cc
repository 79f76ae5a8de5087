#include "core/util/memory.h"

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace piazza {

void ReleaseFreeMemory() {
#if defined(__GLIBC__)
  malloc_trim(0);
#endif
}

}  // namespace piazza
