/* SPDX-License-Identifier: MIT */
/* Private: a strict reader and writer for the YAML subset that OpenCV's cv::FileStorage uses. */
#include "fsyaml.h"

#include "rigcal/rigfile.h"

#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

/* What cv::FileStorage writes, and what this reader accepts:
 *   %YAML:1.0 (or %YAML 1.x) directive, "---", block mappings by indentation, scalars plain or
 *   quoted, "!!tag" before a nested mapping (!!opencv-matrix), flow sequences "[ a, b ]" that
 *   may span lines, block sequences of scalars ("- value"), '#' comments.
 * Anything else (flow mappings, anchors, multi-line scalars, tabs for indentation) is refused
 * with the line number rather than guessed at. */

typedef struct {
    int indent;
    int number; /* 1-based physical line */
    char *text; /* content without indentation, comment and trailing blanks */
} line_t;

typedef struct {
    line_t *lines;
    size_t n, pos;
    char *msg;
    size_t msg_size;
} parser_t;

static rigcal_status_t fail(parser_t *p, int line, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static rigcal_status_t fail(parser_t *p, int line, const char *fmt, ...)
{
    if (p->msg && p->msg_size) {
        int k = snprintf(p->msg, p->msg_size, "line %d: ", line);
        if (k >= 0 && (size_t)k < p->msg_size) {
            va_list ap;
            va_start(ap, fmt);
            vsnprintf(p->msg + k, p->msg_size - (size_t)k, fmt, ap);
            va_end(ap);
        }
    }
    return RIGCAL_STATUS_FORMAT;
}

static void set_msg(char *msg, size_t msg_size, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static void set_msg(char *msg, size_t msg_size, const char *fmt, ...)
{
    if (!msg || !msg_size)
        return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, msg_size, fmt, ap);
    va_end(ap);
}

/* Frees what a node holds, not the node itself (children live in their parent's array). */
static void node_clear(fs_node_t *node)
{
    for (size_t i = 0; i < node->n_children; i++)
        node_clear(&node->children[i]);
    free(node->children);
    free(node->key);
    free(node->value);
    free(node->tag);
    memset(node, 0, sizeof *node);
}

void fs_node_free(fs_node_t *node)
{
    if (!node)
        return;
    node_clear(node);
    free(node);
}

static char *dup_range(const char *s, size_t n)
{
    char *d = malloc(n + 1);
    if (d) {
        memcpy(d, s, n);
        d[n] = '\0';
    }
    return d;
}

/* Appends a zeroed child and returns it, or NULL on allocation failure. */
static fs_node_t *add_child(fs_node_t *parent)
{
    if (parent->n_children == parent->cap_children) {
        size_t cap = parent->cap_children ? 2 * parent->cap_children : 8;
        fs_node_t *c = realloc(parent->children, cap * sizeof *c);
        if (!c)
            return NULL;
        parent->children = c;
        parent->cap_children = cap;
    }
    fs_node_t *c = &parent->children[parent->n_children++];
    memset(c, 0, sizeof *c);
    return c;
}

/* Splits the text into lines, dropping comments, blank lines, the directive and "---". */
static rigcal_status_t split_lines(parser_t *p, char *buf)
{
    size_t cap = 64;
    p->lines = malloc(cap * sizeof *p->lines);
    if (!p->lines)
        return RIGCAL_STATUS_NOMEM;
    int number = 0;
    char *s = buf;
    while (*s) {
        char *e = strchr(s, '\n');
        char *next = e ? e + 1 : s + strlen(s);
        if (e)
            *e = '\0';
        number++;
        size_t len = strlen(s);
        if (len && s[len - 1] == '\r')
            s[--len] = '\0';
        /* A '#' starts a comment outside quotes when at the start or after a blank. */
        char quote = 0;
        for (size_t i = 0; i < len; i++) {
            if (quote) {
                if (s[i] == '\\' && quote == '"' && i + 1 < len)
                    i++;
                else if (s[i] == quote)
                    quote = 0;
            } else if (s[i] == '"' || s[i] == '\'') {
                quote = s[i];
            } else if (s[i] == '#' && (i == 0 || s[i - 1] == ' ')) {
                s[i] = '\0';
                len = i;
                break;
            }
        }
        while (len && s[len - 1] == ' ')
            s[--len] = '\0';
        int indent = 0;
        while (s[indent] == ' ')
            indent++;
        if (s[indent] == '\t')
            return fail(p, number, "tab used for indentation");
        char *t = s + indent;
        if (*t && !(number == 1 && t[0] == '%') && strcmp(t, "---") && strcmp(t, "...")) {
            if (t[0] == '%')
                return fail(p, number, "directive '%s' after the first line", t);
            if (p->n == cap) {
                cap *= 2;
                line_t *l = realloc(p->lines, cap * sizeof *l);
                if (!l)
                    return RIGCAL_STATUS_NOMEM;
                p->lines = l;
            }
            p->lines[p->n++] = (line_t){indent, number, t};
        }
        s = next;
    }
    return RIGCAL_STATUS_OK;
}

/* A plain or quoted scalar; quotes removed, escapes \" \\ \n \t resolved. */
static rigcal_status_t parse_scalar(parser_t *p, fs_node_t *node, const char *t, int line)
{
    size_t n = strlen(t);
    node->kind = FS_SCALAR;
    if (n && (t[0] == '"' || t[0] == '\'')) {
        char q = t[0];
        if (n < 2 || t[n - 1] != q)
            return fail(p, line, "unterminated quoted string");
        char *v = malloc(n);
        if (!v)
            return RIGCAL_STATUS_NOMEM;
        size_t k = 0;
        for (size_t i = 1; i + 1 < n; i++) {
            char c = t[i];
            if (q == '"' && c == '\\' && i + 2 < n) {
                char e = t[++i];
                c = e == 'n' ? '\n' : e == 't' ? '\t' : e;
            } else if (q == '\'' && c == '\'' && i + 2 < n && t[i + 1] == '\'') {
                i++;
            }
            v[k++] = c;
        }
        v[k] = '\0';
        node->value = v;
        return RIGCAL_STATUS_OK;
    }
    if (n && (t[0] == '{' || t[0] == '&' || t[0] == '*' || t[0] == '|' || t[0] == '>'))
        return fail(p, line, "unsupported YAML construct '%c'", t[0]);
    node->value = dup_range(t, n);
    return node->value ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOMEM;
}

/* A flow sequence "[ a, b, ... ]" starting at `t` on the current line, joined with following
 * lines until the bracket closes. Advances p->pos past the lines used. */
static rigcal_status_t parse_flow_seq(parser_t *p, fs_node_t *node, const char *t, int line)
{
    node->kind = FS_SEQ;
    size_t total = strlen(t) + 1;
    size_t last = p->pos;
    const char *scan = t;
    while (!strchr(scan, ']')) {
        if (last + 1 >= p->n)
            return fail(p, line, "'[' without a closing ']'");
        last++;
        scan = p->lines[last].text;
        total += strlen(scan) + 1;
    }
    char *joined = malloc(total + 1);
    if (!joined)
        return RIGCAL_STATUS_NOMEM;
    joined[0] = '\0';
    strcat(joined, t);
    for (size_t i = p->pos + 1; i <= last; i++) {
        strcat(joined, " ");
        strcat(joined, p->lines[i].text);
    }
    p->pos = last;
    rigcal_status_t st = RIGCAL_STATUS_OK;
    char *s = joined + 1; /* after '[' */
    char *close = strchr(s, ']');
    if (close[1] != '\0') {
        st = fail(p, line, "text after ']'");
        goto out;
    }
    *close = '\0';
    for (;;) {
        while (*s == ' ')
            s++;
        if (*s == '\0')
            break;
        char *comma = strchr(s, ',');
        char *end = comma ? comma : s + strlen(s);
        char *e = end;
        while (e > s && e[-1] == ' ')
            e--;
        if (e == s) {
            st = fail(p, line, "empty item in '[ ]'");
            goto out;
        }
        char saved = *e;
        *e = '\0';
        fs_node_t *c = add_child(node);
        if (!c) {
            st = RIGCAL_STATUS_NOMEM;
            goto out;
        }
        c->line = line;
        if (strchr(s, '[') || strchr(s, '{')) {
            st = fail(p, line, "nested collections in '[ ]' are not supported");
            goto out;
        }
        st = parse_scalar(p, c, s, line);
        *e = saved;
        if (st != RIGCAL_STATUS_OK)
            goto out;
        if (!comma)
            break;
        s = comma + 1;
    }
out:
    free(joined);
    return st;
}

static rigcal_status_t parse_block(parser_t *p, fs_node_t *node, int indent, int depth);

/* "- x" or a lone "-": a block sequence item. */
static int is_item(const char *t)
{
    return t[0] == '-' && (t[1] == ' ' || t[1] == '\0');
}

/* The value part of "key: rest" or "- rest": a scalar, a flow sequence, or (rest empty or a
 * lone tag) a nested block on the following, deeper-indented lines. */
static rigcal_status_t parse_value(parser_t *p, fs_node_t *node, const char *rest, int indent,
                                   int line, int depth)
{
    if (rest[0] == '!' && rest[1] == '!') {
        const char *e = rest + 2;
        while (*e && *e != ' ')
            e++;
        node->tag = dup_range(rest + 2, (size_t)(e - rest - 2));
        if (!node->tag)
            return RIGCAL_STATUS_NOMEM;
        while (*e == ' ')
            e++;
        rest = e;
    }
    if (rest[0] == '[')
        return parse_flow_seq(p, node, rest, line);
    if (rest[0] != '\0')
        return parse_scalar(p, node, rest, line);
    /* Nested block: deeper lines, or a block sequence at the same indentation ("key:\n- a"). */
    if (p->pos + 1 < p->n) {
        const line_t *nx = &p->lines[p->pos + 1];
        int seq_here = nx->indent == indent && is_item(nx->text);
        if (nx->indent > indent || (seq_here && !node->tag)) {
            p->pos++;
            return parse_block(p, node, nx->indent, depth + 1);
        }
    }
    if (node->tag)
        return fail(p, line, "tag '!!%s' without content", node->tag);
    node->kind = FS_SCALAR;
    node->value = dup_range("", 0);
    return node->value ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOMEM;
}

/* Parses lines at exactly `indent` into `node` (a mapping or a block sequence, decided by the
 * first line), leaving p->pos on the last line consumed. */
static rigcal_status_t parse_block(parser_t *p, fs_node_t *node, int indent, int depth)
{
    if (depth > 16)
        return fail(p, p->lines[p->pos].number, "nesting deeper than 16 levels");
    const char *first = p->lines[p->pos].text;
    int is_seq = is_item(first);
    node->kind = is_seq ? FS_SEQ : FS_MAP;
    for (;;) {
        const line_t *ln = &p->lines[p->pos];
        if (ln->indent != indent)
            return fail(p, ln->number, "unexpected indentation");
        const char *t = ln->text;
        fs_node_t *c = add_child(node);
        if (!c)
            return RIGCAL_STATUS_NOMEM;
        c->line = ln->number;
        rigcal_status_t st;
        if (is_seq) {
            if (!is_item(t))
                return fail(p, ln->number, "expected a '- ' sequence item");
            const char *rest = t[1] ? t + 2 : t + 1;
            while (*rest == ' ')
                rest++;
            const char *colon = strstr(rest, ": ");
            if ((colon && rest[0] != '"' && rest[0] != '\'') ||
                (rest[0] && rest[strlen(rest) - 1] == ':'))
                return fail(p, ln->number, "mappings inside sequences are not supported");
            st = parse_value(p, c, rest, indent, ln->number, depth);
        } else {
            const char *colon = strchr(t, ':');
            while (colon && colon[1] != ' ' && colon[1] != '\0')
                colon = strchr(colon + 1, ':');
            if (!colon || colon == t)
                return fail(p, ln->number, "expected 'key: value'");
            for (const char *k = t; k < colon; k++)
                if (*k == ' ' || *k == '"' || *k == '\'' || *k == '[' || *k == '{')
                    return fail(p, ln->number, "unsupported key '%.*s'", (int)(colon - t), t);
            c->key = dup_range(t, (size_t)(colon - t));
            if (!c->key)
                return RIGCAL_STATUS_NOMEM;
            for (size_t i = 0; i + 1 < node->n_children; i++)
                if (!strcmp(node->children[i].key, c->key))
                    return fail(p, ln->number, "duplicate key '%s'", c->key);
            const char *rest = colon + 1;
            while (*rest == ' ')
                rest++;
            st = parse_value(p, c, rest, indent, ln->number, depth);
        }
        if (st != RIGCAL_STATUS_OK)
            return st;
        if (p->pos + 1 >= p->n)
            return RIGCAL_STATUS_OK;
        const line_t *nx = &p->lines[p->pos + 1];
        /* A sequence written at its key's indentation ends where the mapping resumes. */
        if (nx->indent < indent || (is_seq && nx->indent == indent && !is_item(nx->text)))
            return RIGCAL_STATUS_OK;
        p->pos++;
    }
}

rigcal_status_t fs_parse(fs_node_t **root, char *msg, size_t msg_size, const char *text,
                         size_t length)
{
    if (!root || (!text && length))
        return RIGCAL_STATUS_INVAL;
    *root = NULL;
    parser_t p = {NULL, 0, 0, msg, msg_size};
    if (memchr(text, '\0', length))
        return fail(&p, 0, "NUL byte in text");
    char *buf = dup_range(text, length);
    fs_node_t *node = calloc(1, sizeof *node);
    rigcal_status_t st = buf && node ? split_lines(&p, buf) : RIGCAL_STATUS_NOMEM;
    if (st == RIGCAL_STATUS_OK) {
        node->kind = FS_MAP;
        node->line = 1;
        if (p.n > 0) {
            if (p.lines[0].indent != 0)
                st = fail(&p, p.lines[0].number, "the document must start at column 1");
            else if (p.lines[0].text[0] == '-')
                st = fail(&p, p.lines[0].number, "the document must be a mapping");
            else
                st = parse_block(&p, node, 0, 0);
            if (st == RIGCAL_STATUS_OK && p.pos + 1 < p.n)
                st = fail(&p, p.lines[p.pos + 1].number, "unexpected indentation");
        }
    }
    free(p.lines);
    free(buf);
    if (st != RIGCAL_STATUS_OK) {
        fs_node_free(node);
        if (st == RIGCAL_STATUS_NOMEM)
            set_msg(msg, msg_size, "out of memory");
        return st;
    }
    *root = node;
    return RIGCAL_STATUS_OK;
}

const fs_node_t *fs_get(const fs_node_t *map, const char *key)
{
    if (!map || map->kind != FS_MAP)
        return NULL;
    for (size_t i = 0; i < map->n_children; i++)
        if (!strcmp(map->children[i].key, key))
            return &map->children[i];
    return NULL;
}

/* Parses the whole scalar as a finite number. strtod is checked to consume everything, so a
 * locale with a decimal comma fails loudly instead of reading "1.5" as 1. */
static int scalar_double(double *out, const char *s)
{
    if (!s || !*s)
        return -1;
    char *end = NULL;
    errno = 0;
    double v = strtod(s, &end);
    if (*end != '\0' || errno == ERANGE || !isfinite(v))
        return -1;
    *out = v;
    return 0;
}

rigcal_status_t fs_get_double(double *out, char *msg, size_t msg_size, const fs_node_t *map,
                              const char *key)
{
    const fs_node_t *n = fs_get(map, key);
    if (!n) {
        set_msg(msg, msg_size, "missing key '%s'", key);
        return RIGCAL_STATUS_NOTFOUND;
    }
    if (n->kind != FS_SCALAR || scalar_double(out, n->value) != 0) {
        set_msg(msg, msg_size, "line %d: '%s' is not a finite number", n->line, key);
        return RIGCAL_STATUS_FORMAT;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t fs_get_int(int *out, char *msg, size_t msg_size, const fs_node_t *map,
                           const char *key)
{
    double v;
    rigcal_status_t st = fs_get_double(&v, msg, msg_size, map, key);
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (v != floor(v) || v < INT_MIN || v > INT_MAX) {
        set_msg(msg, msg_size, "line %d: '%s' is not a whole number", fs_get(map, key)->line, key);
        return RIGCAL_STATUS_FORMAT;
    }
    *out = (int)v;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t fs_get_matrix(double *values, size_t capacity, int *rows, int *cols, char *msg,
                              size_t msg_size, const fs_node_t *map, const char *key)
{
    const fs_node_t *n = fs_get(map, key);
    if (!n) {
        set_msg(msg, msg_size, "missing key '%s'", key);
        return RIGCAL_STATUS_NOTFOUND;
    }
    const fs_node_t *data = n;
    int r = 1, c = 0;
    if (n->kind == FS_MAP) {
        char sub[160];
        if (fs_get_int(&r, sub, sizeof sub, n, "rows") != RIGCAL_STATUS_OK ||
            fs_get_int(&c, sub, sizeof sub, n, "cols") != RIGCAL_STATUS_OK) {
            set_msg(msg, msg_size, "line %d: matrix '%s': %s", n->line, key, sub);
            return RIGCAL_STATUS_FORMAT;
        }
        const fs_node_t *dt = fs_get(n, "dt");
        if (dt && (dt->kind != FS_SCALAR || (strcmp(dt->value, "d") && strcmp(dt->value, "f")))) {
            set_msg(msg, msg_size, "line %d: matrix '%s': element type must be d or f", n->line,
                    key);
            return RIGCAL_STATUS_FORMAT;
        }
        data = fs_get(n, "data");
        if (!data || data->kind != FS_SEQ) {
            set_msg(msg, msg_size, "line %d: matrix '%s' has no data list", n->line, key);
            return RIGCAL_STATUS_FORMAT;
        }
    } else if (n->kind == FS_SEQ) {
        c = (int)n->n_children;
    } else {
        set_msg(msg, msg_size, "line %d: '%s' is not a matrix", n->line, key);
        return RIGCAL_STATUS_FORMAT;
    }
    if (r <= 0 || c <= 0 || (size_t)r * (size_t)c != data->n_children) {
        set_msg(msg, msg_size, "line %d: matrix '%s' is %dx%d but holds %zu values", n->line, key,
                r, c, data->n_children);
        return RIGCAL_STATUS_FORMAT;
    }
    *rows = r;
    *cols = c;
    if (data->n_children > capacity) {
        set_msg(msg, msg_size, "line %d: matrix '%s' has %zu values, at most %zu expected", n->line,
                key, data->n_children, capacity);
        return RIGCAL_STATUS_RANGE;
    }
    for (size_t i = 0; i < data->n_children; i++) {
        const fs_node_t *e = &data->children[i];
        if (e->kind != FS_SCALAR || scalar_double(&values[i], e->value) != 0) {
            set_msg(msg, msg_size, "line %d: matrix '%s' element %zu is not a finite number",
                    e->line, key, i);
            return RIGCAL_STATUS_FORMAT;
        }
    }
    return RIGCAL_STATUS_OK;
}

/* ---- Writing ------------------------------------------------------------------------------- */

static void w_append(fs_writer_t *w, const char *s, size_t n)
{
    if (w->failed)
        return;
    if (w->length + n + 1 > w->capacity) {
        size_t cap = w->capacity ? w->capacity : 1024;
        while (cap < w->length + n + 1)
            cap *= 2;
        char *d = realloc(w->data, cap);
        if (!d) {
            w->failed = 1;
            return;
        }
        w->data = d;
        w->capacity = cap;
    }
    memcpy(w->data + w->length, s, n);
    w->length += n;
    w->data[w->length] = '\0';
}

static void w_printf(fs_writer_t *w, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

static void w_printf(fs_writer_t *w, const char *fmt, ...)
{
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (n < 0 || (size_t)n >= sizeof buf) {
        w->failed = 1;
        return;
    }
    w_append(w, buf, (size_t)n);
}

/* %.17g round-trips every double; a trailing '.' keeps FileStorage reading it as real. */
static void format_double(char out[40], double v)
{
    snprintf(out, 40, "%.17g", v);
    if (!strpbrk(out, ".eEni"))
        strcat(out, ".");
}

void fs_writer_init(fs_writer_t *w)
{
    memset(w, 0, sizeof *w);
    w_append(w, "%YAML:1.0\n---\n", 14);
}

void fs_write_int(fs_writer_t *w, const char *key, long value)
{
    w_printf(w, "%s: %ld\n", key, value);
}

void fs_write_double(fs_writer_t *w, const char *key, double value)
{
    char num[40];
    format_double(num, value);
    w_printf(w, "%s: %s\n", key, num);
}

void fs_write_string(fs_writer_t *w, const char *key, const char *value)
{
    w_printf(w, "%s: \"", key);
    for (const char *s = value; *s; s++) {
        if (*s == '"' || *s == '\\')
            w_append(w, "\\", 1);
        if (*s == '\n')
            w_append(w, "\\n", 2);
        else
            w_append(w, s, 1);
    }
    w_append(w, "\"\n", 2);
}

void fs_write_matrix(fs_writer_t *w, const char *key, int rows, int cols, const double *values)
{
    w_printf(w, "%s: !!opencv-matrix\n   rows: %d\n   cols: %d\n   dt: d\n   data: [ ", key, rows,
             cols);
    for (int i = 0; i < rows * cols; i++) {
        char num[40];
        format_double(num, values[i]);
        int last = i + 1 == rows * cols;
        w_printf(w, "%s%s", num, last ? " ]\n" : (i + 1) % 4 == 0 ? ",\n      " : ", ");
    }
}

void fs_write_raw(fs_writer_t *w, const char *text)
{
    w_append(w, text, strlen(text));
}

uint32_t fs_crc32(const void *data, size_t length)
{
    /* Bitwise: files here are a few KiB, and a table would be 1 KiB of state for nothing. */
    const uint8_t *p = data;
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < length; i++) {
        crc ^= p[i];
        for (int k = 0; k < 8; k++)
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

#define SEAL_KEY "rigcal_checksum: \"crc32:"

void fs_writer_seal(fs_writer_t *w)
{
    if (w->failed)
        return;
    w_printf(w, SEAL_KEY "%08x\"\n", (unsigned)fs_crc32(w->data, w->length));
}

rigcal_status_t fs_verify_seal(char *msg, size_t msg_size, const char *text, size_t length)
{
    /* The seal line is the last line; trailing newlines/blanks after it are allowed. */
    size_t end = length;
    while (end > 0 && (text[end - 1] == '\n' || text[end - 1] == '\r' || text[end - 1] == ' '))
        end--;
    size_t start = end;
    while (start > 0 && text[start - 1] != '\n')
        start--;
    size_t keylen = strlen(SEAL_KEY);
    unsigned stored = 0;
    char tail[4] = "";
    char line[64];
    size_t n = end - start;
    if (n >= sizeof line || n < keylen || memcmp(text + start, SEAL_KEY, keylen) != 0) {
        set_msg(msg, msg_size,
                "no rigcal_checksum line at the end: the file is truncated or "
                "was not written whole");
        return RIGCAL_STATUS_FORMAT;
    }
    memcpy(line, text + start + keylen, n - keylen);
    line[n - keylen] = '\0';
    /* Exactly the 8 lowercase hex digits the writer prints: sscanf alone would also take "ABCD",
     * and a flipped case bit would then pass unnoticed. */
    if (strspn(line, "0123456789abcdef") != 8 || sscanf(line, "%8x%3s", &stored, tail) != 2 ||
        strcmp(tail, "\"") || strlen(line) != 9) {
        set_msg(msg, msg_size, "malformed rigcal_checksum line");
        return RIGCAL_STATUS_FORMAT;
    }
    uint32_t actual = fs_crc32(text, start);
    if (actual != stored) {
        set_msg(msg, msg_size,
                "checksum mismatch (file says %08x, content is %08x): the file "
                "is corrupt or was edited",
                stored, (unsigned)actual);
        return RIGCAL_STATUS_FORMAT;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t fs_writer_finish(fs_writer_t *w)
{
    return w->failed || !w->data ? RIGCAL_STATUS_NOMEM : RIGCAL_STATUS_OK;
}

void fs_writer_free(fs_writer_t *w)
{
    free(w->data);
    memset(w, 0, sizeof *w);
}

/* ---- Files --------------------------------------------------------------------------------- */

static int write_all(int fd, const uint8_t *p, size_t n)
{
    while (n > 0) {
        ssize_t put = write(fd, p, n);
        if (put < 0 && errno == EINTR)
            continue;
        if (put < 0)
            return -1;
        p += put;
        n -= (size_t)put;
    }
    return 0;
}

rigcal_status_t rigcal_file_write_atomic(const char *path, const void *data, size_t size, char *msg,
                                         size_t msg_size)
{
    set_msg(msg, msg_size, "%s", "");
    size_t len = path ? strlen(path) : 0;
    if (len == 0 || path[len - 1] == '/' || (!data && size)) {
        set_msg(msg, msg_size, "%s", !data && size ? "no data given" : "no file name given");
        return RIGCAL_STATUS_INVAL;
    }
    const char *slash = strrchr(path, '/');
    const size_t dir_len = slash ? (size_t)(slash - path) + 1 : 0; /* with the '/' */
    const char *base = path + dir_len;
    char *tmp = malloc(dir_len + 256);
    char *dir = malloc(dir_len + 2);
    if (!tmp || !dir) {
        free(tmp);
        free(dir);
        set_msg(msg, msg_size, "out of memory writing '%s'", path);
        return RIGCAL_STATUS_NOMEM;
    }
    if (dir_len) {
        memcpy(dir, path, dir_len);
        dir[dir_len] = '\0';
    } else {
        strcpy(dir, ".");
    }
    /* O_EXCL with our own name instead of mkstemp, so the new file gets 0666 & ~umask like any
     * file the user creates, not mkstemp's 0600. */
    int fd = -1;
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    for (unsigned attempt = 0; attempt < 100 && fd < 0; attempt++) {
        snprintf(tmp, dir_len + 256, "%.*s.%.200s.tmp-%ld-%lx", (int)dir_len, path, base,
                 (long)getpid(), (unsigned long)ts.tv_nsec + attempt);
        fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
        if (fd < 0 && errno != EEXIST)
            break;
    }
    rigcal_status_t st = RIGCAL_STATUS_OK;
    if (fd < 0) {
        set_msg(msg, msg_size, "cannot create a temporary file in '%s' for '%s': %s", dir, path,
                strerror(errno));
        st = RIGCAL_STATUS_IO;
    } else {
        const char *failed = NULL;
        if (write_all(fd, data, size) != 0)
            failed = "write";
        else if (fsync(fd) != 0)
            failed = "sync";
        int e = errno;
        if (close(fd) != 0 && !failed) {
            failed = "close";
            e = errno;
        }
        if (!failed && rename(tmp, path) != 0) {
            failed = "rename the temporary file onto";
            e = errno;
        }
        if (failed) {
            unlink(tmp);
            set_msg(msg, msg_size, "cannot %s '%s': %s", failed, path, strerror(e));
            st = RIGCAL_STATUS_IO;
        } else {
            /* Make the rename itself durable. Best effort: the new file is already complete and
             * in place, and some file systems cannot sync a folder. */
            int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
            if (dfd >= 0) {
                (void)fsync(dfd);
                close(dfd);
            }
        }
    }
    free(tmp);
    free(dir);
    return st;
}

rigcal_status_t fs_read_file(char **data, size_t *length, char *msg, size_t msg_size,
                             const char *path, size_t max_bytes)
{
    if (!data || !length || !path)
        return RIGCAL_STATUS_INVAL;
    *data = NULL;
    *length = 0;
    FILE *f = fopen(path, "rb");
    if (!f) {
        set_msg(msg, msg_size, "cannot open %s: %s", path, strerror(errno));
        return RIGCAL_STATUS_IO;
    }
    size_t cap = 4096, n = 0;
    char *buf = malloc(cap + 1);
    rigcal_status_t st = buf ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOMEM;
    while (st == RIGCAL_STATUS_OK) {
        if (n == cap) {
            if (cap >= max_bytes) {
                set_msg(msg, msg_size, "%s is larger than %zu bytes", path, max_bytes);
                st = RIGCAL_STATUS_RANGE;
                break;
            }
            cap = cap * 2 > max_bytes ? max_bytes : cap * 2;
            char *b = realloc(buf, cap + 1);
            if (!b) {
                st = RIGCAL_STATUS_NOMEM;
                break;
            }
            buf = b;
        }
        size_t k = fread(buf + n, 1, cap - n, f);
        n += k;
        if (k == 0) {
            if (ferror(f)) {
                set_msg(msg, msg_size, "cannot read %s: %s", path, strerror(errno));
                st = RIGCAL_STATUS_IO;
            }
            break;
        }
    }
    fclose(f);
    if (st != RIGCAL_STATUS_OK) {
        free(buf);
        return st;
    }
    buf[n] = '\0';
    *data = buf;
    *length = n;
    return RIGCAL_STATUS_OK;
}
