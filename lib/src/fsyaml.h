/* SPDX-License-Identifier: MIT */
/* Private: a strict reader and writer for the YAML subset that OpenCV's cv::FileStorage uses. */
#ifndef RIGCAL_FSYAML_H
#define RIGCAL_FSYAML_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/status.h"

/* A node of the document tree. Mappings keep their keys in file order. */
typedef enum { FS_SCALAR, FS_MAP, FS_SEQ } fs_kind_t;

typedef struct fs_node {
    fs_kind_t kind;
    char *key;   /* in a mapping: the key; otherwise NULL */
    char *value; /* scalar: its text, quotes removed */
    char *tag;   /* e.g. "opencv-matrix" for "!!opencv-matrix"; NULL if none */
    int line;    /* 1-based line where the node starts */
    struct fs_node *children;
    size_t n_children, cap_children;
} fs_node_t;

/* Parses `text` (length bytes). On success *root is a FS_MAP the caller frees with
 * fs_node_free. On failure returns FORMAT (or NOMEM) and writes "line N: why" to `msg`. */
rigcal_status_t fs_parse(fs_node_t **root, char *msg, size_t msg_size, const char *text,
                         size_t length);
void fs_node_free(fs_node_t *node);

/* The child of mapping `map` named `key`, or NULL. */
const fs_node_t *fs_get(const fs_node_t *map, const char *key);

/* A scalar as a finite double / int. FORMAT with a message naming the key otherwise. */
rigcal_status_t fs_get_double(double *out, char *msg, size_t msg_size, const fs_node_t *map,
                              const char *key);
rigcal_status_t fs_get_int(int *out, char *msg, size_t msg_size, const fs_node_t *map,
                           const char *key);

/* A matrix: an `!!opencv-matrix` (or untagged ROS-style) mapping with rows, cols, data, or a
 * plain sequence of numbers (rows = 1). Fills at most `capacity` values; *rows and *cols get
 * the shape. RANGE if it holds more than `capacity` values, FORMAT if malformed, NOTFOUND if the
 * key is absent (msg names the key in each case). */
rigcal_status_t fs_get_matrix(double *values, size_t capacity, int *rows, int *cols, char *msg,
                              size_t msg_size, const fs_node_t *map, const char *key);

/* ---- Writing ---------------------------------------------------------------------------------
 * A growing text buffer. Errors are sticky: after a failed append every call is a no-op and
 * fs_writer_finish reports NOMEM. */
typedef struct {
    char *data;
    size_t length, capacity;
    int failed;
} fs_writer_t;

void fs_writer_init(fs_writer_t *w); /* writes the "%YAML:1.0\n---\n" header */
void fs_write_int(fs_writer_t *w, const char *key, long value);
void fs_write_double(fs_writer_t *w, const char *key, double value);
void fs_write_string(fs_writer_t *w, const char *key, const char *value);
void fs_write_matrix(fs_writer_t *w, const char *key, int rows, int cols, const double *values);
void fs_write_raw(fs_writer_t *w, const char *text);
/* Appends the last line, `rigcal_checksum: "crc32:XXXXXXXX"`, the CRC-32 of every byte before it,
 * so a truncated or altered file is refused by fs_verify_seal. Nothing may be written after. */
void fs_writer_seal(fs_writer_t *w);

/* Checks the seal of a file written with fs_writer_seal: its last line must be the checksum
 * line and match the bytes before it. FORMAT with a message otherwise. */
rigcal_status_t fs_verify_seal(char *msg, size_t msg_size, const char *text, size_t length);

/* CRC-32 (IEEE 802.3, the zlib/PNG polynomial, reflected 0xEDB88320). */
uint32_t fs_crc32(const void *data, size_t length);

/* Returns OK and leaves the text in w->data, or NOMEM. */
rigcal_status_t fs_writer_finish(fs_writer_t *w);
void fs_writer_free(fs_writer_t *w);

/* Reads a whole file of at most `max_bytes` into a NUL-terminated malloc'd buffer. IO / RANGE
 * with a message. */
rigcal_status_t fs_read_file(char **data, size_t *length, char *msg, size_t msg_size,
                             const char *path, size_t max_bytes);

#endif
