/* SPDX-License-Identifier: MIT */
/* Heap meter preloaded by `cross/footprint.sh --heap`: peak live heap bytes and allocation count
 * of one run, natively or under qemu-user (where valgrind cannot follow the program).
 *
 * Every allocation entry point of glibc is wrapped and forwarded to glibc's own __libc_*
 * functions (exported for exactly this use), so no dlsym bootstrap is needed. Bytes are counted
 * as malloc_usable_size() reports them: what the allocator really set aside, not what was asked.
 * The result is appended at exit to the file named by HEAPPEAK_OUT, or written to stderr. */
#include <errno.h>
#include <fcntl.h>
#include <malloc.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

extern void *__libc_malloc(size_t size);
extern void *__libc_calloc(size_t count, size_t size);
extern void *__libc_realloc(void *ptr, size_t size);
extern void *__libc_memalign(size_t alignment, size_t size);
extern void __libc_free(void *ptr);

static size_t live_bytes, peak_bytes, allocations;

static void note_alloc(void *p)
{
    if (!p)
        return;
    size_t now = __atomic_add_fetch(&live_bytes, malloc_usable_size(p), __ATOMIC_RELAXED);
    __atomic_add_fetch(&allocations, 1, __ATOMIC_RELAXED);
    size_t peak = __atomic_load_n(&peak_bytes, __ATOMIC_RELAXED);
    while (now > peak &&
           !__atomic_compare_exchange_n(&peak_bytes, &peak, now, 1, __ATOMIC_RELAXED,
                                        __ATOMIC_RELAXED))
        ;
}

static void note_free(void *p)
{
    if (p)
        __atomic_sub_fetch(&live_bytes, malloc_usable_size(p), __ATOMIC_RELAXED);
}

void *malloc(size_t size)
{
    void *p = __libc_malloc(size);
    note_alloc(p);
    return p;
}

void *calloc(size_t count, size_t size)
{
    void *p = __libc_calloc(count, size);
    note_alloc(p);
    return p;
}

void *realloc(void *ptr, size_t size)
{
    size_t before = ptr ? malloc_usable_size(ptr) : 0;
    void *p = __libc_realloc(ptr, size);
    /* NULL with size > 0 leaves ptr allocated; realloc(ptr, 0) frees it. */
    if (p || size == 0)
        __atomic_sub_fetch(&live_bytes, before, __ATOMIC_RELAXED);
    note_alloc(p);
    return p;
}

void *memalign(size_t alignment, size_t size)
{
    void *p = __libc_memalign(alignment, size);
    note_alloc(p);
    return p;
}

void *aligned_alloc(size_t alignment, size_t size)
{
    return memalign(alignment, size);
}

int posix_memalign(void **out, size_t alignment, size_t size)
{
    if (alignment % sizeof(void *) != 0 || (alignment & (alignment - 1)) != 0)
        return EINVAL;
    void *p = memalign(alignment, size);
    if (!p)
        return ENOMEM;
    *out = p;
    return 0;
}

void *valloc(size_t size)
{
    return memalign((size_t)sysconf(_SC_PAGESIZE), size);
}

void free(void *ptr)
{
    note_free(ptr);
    __libc_free(ptr);
}

__attribute__((destructor)) static void heappeak_report(void)
{
    char line[160];
    int n = snprintf(line, sizeof line,
                     "heappeak: pid %ld peak %zu bytes, %zu allocations, %zu bytes live at exit\n",
                     (long)getpid(), peak_bytes, allocations, live_bytes);
    if (n <= 0)
        return;
    const char *path = getenv("HEAPPEAK_OUT");
    int fd = path ? open(path, O_WRONLY | O_CREAT | O_APPEND, 0644) : 2;
    if (fd < 0)
        return;
    ssize_t written = write(fd, line, (size_t)n < sizeof line ? (size_t)n : sizeof line - 1);
    (void)written;
    if (fd != 2)
        close(fd);
}
