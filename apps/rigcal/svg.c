/* SPDX-License-Identifier: MIT */
/* A small SVG writer for the plots of rigcal validate. */
#include "svg.h"

#include <math.h>

void svg_begin(FILE *f, double width, double height)
{
    fprintf(f,
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" "
            "viewBox=\"0 0 %.0f %.0f\" font-family=\"sans-serif\" font-size=\"12\">\n"
            "<rect width=\"100%%\" height=\"100%%\" fill=\"white\"/>\n",
            width, height, width, height);
}

void svg_end(FILE *f)
{
    fputs("</svg>\n", f);
}

static double axis_value(double v, int log_axis)
{
    return log_axis ? log10(v) : v;
}

void svg_map(const svg_panel_t *p, double x, double y, double *px, double *py)
{
    const double ax0 = axis_value(p->x0, p->log_x), ax1 = axis_value(p->x1, p->log_x);
    const double ay0 = axis_value(p->y0, p->log_y), ay1 = axis_value(p->y1, p->log_y);
    const double tx = (axis_value(x, p->log_x) - ax0) / (ax1 - ax0);
    const double ty = (axis_value(y, p->log_y) - ay0) / (ay1 - ay0);
    *px = p->left + tx * p->width;
    *py = p->y_down ? p->top + ty * p->height : p->top + (1 - ty) * p->height;
}

void svg_text(FILE *f, double x, double y, const char *anchor, const char *colour, const char *text)
{
    fprintf(f, "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"%s\" fill=\"%s\">", x, y, anchor, colour);
    for (const char *c = text; *c; c++) {
        if (*c == '<')
            fputs("&lt;", f);
        else if (*c == '>')
            fputs("&gt;", f);
        else if (*c == '&')
            fputs("&amp;", f);
        else
            fputc(*c, f);
    }
    fputs("</text>\n", f);
}

/* Tick values along one axis: decades of a log axis, five steps of a linear one. */
static int ticks(double *out, int cap, double a, double b, int log_axis)
{
    int n = 0;
    if (log_axis) {
        for (double e = floor(log10(a)); e <= ceil(log10(b)) && n < cap; e++) {
            const double v = pow(10, e);
            if (v >= a * (1 - 1e-9) && v <= b * (1 + 1e-9))
                out[n++] = v;
        }
        return n;
    }
    for (int i = 0; i <= 5 && n < cap; i++)
        out[n++] = a + (b - a) * i / 5.0;
    return n;
}

void svg_axes(FILE *f, const svg_panel_t *p, const char *title, const char *x_label,
              const char *y_label)
{
    fprintf(f,
            "<rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" height=\"%.1f\" fill=\"none\" "
            "stroke=\"black\"/>\n",
            p->left, p->top, p->width, p->height);
    svg_text(f, p->left + p->width / 2, p->top - 10, "middle", "black", title);
    svg_text(f, p->left + p->width / 2, p->top + p->height + 34, "middle", "black", x_label);
    fprintf(f, "<g transform=\"translate(%.1f %.1f) rotate(-90)\">", p->left - 52,
            p->top + p->height / 2);
    svg_text(f, 0, 0, "middle", "black", y_label);
    fputs("</g>\n", f);
    double t[16], px, py;
    char label[32];
    int n = ticks(t, 16, p->x0, p->x1, p->log_x);
    for (int i = 0; i < n; i++) {
        svg_map(p, t[i], p->y_down ? p->y1 : p->y0, &px, &py);
        fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"black\"/>\n", px,
                py, px, py - 5);
        snprintf(label, sizeof label, "%g", t[i]);
        svg_text(f, px, py + 16, "middle", "black", label);
    }
    n = ticks(t, 16, p->y0, p->y1, p->log_y);
    for (int i = 0; i < n; i++) {
        svg_map(p, p->x0, t[i], &px, &py);
        fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"black\"/>\n", px,
                py, px + 5, py);
        snprintf(label, sizeof label, "%g", t[i]);
        svg_text(f, px - 4, py + 4, "end", "black", label);
    }
}

void svg_polyline(FILE *f, const svg_panel_t *p, const double *x, const double *y, int n,
                  const char *colour, int dashed)
{
    fprintf(f, "<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"1.5\"%s points=\"", colour,
            dashed ? " stroke-dasharray=\"5 3\"" : "");
    for (int i = 0; i < n; i++) {
        if (!isfinite(x[i]) || !isfinite(y[i]) || (p->log_x && x[i] <= 0) ||
            (p->log_y && y[i] <= 0))
            continue;
        double px, py;
        svg_map(p, x[i], y[i], &px, &py);
        fprintf(f, "%.1f,%.1f ", px, py);
    }
    fputs("\"/>\n", f);
}

void svg_marker(FILE *f, const svg_panel_t *p, double x, double y, const char *colour, int filled)
{
    if (!isfinite(x) || !isfinite(y) || (p->log_x && x <= 0) || (p->log_y && y <= 0))
        return;
    double px, py;
    svg_map(p, x, y, &px, &py);
    if (filled)
        fprintf(f, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"3.5\" fill=\"%s\"/>\n", px, py, colour);
    else
        fprintf(f,
                "<rect x=\"%.1f\" y=\"%.1f\" width=\"7\" height=\"7\" fill=\"none\" "
                "stroke=\"%s\"/>\n",
                px - 3.5, py - 3.5, colour);
}

void svg_arrow(FILE *f, const svg_panel_t *p, double x, double y, double dx, double dy,
               const char *colour)
{
    double px, py;
    svg_map(p, x, y, &px, &py);
    const double len = hypot(dx, dy);
    fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"%s\"/>\n", px, py,
            px + dx, py + dy, colour);
    if (len > 4) {
        /* A head of two short strokes at 25 degrees either side of the shaft. */
        const double ux = dx / len, uy = dy / len, h = fmin(4.0, 0.4 * len);
        for (int s = -1; s <= 1; s += 2) {
            const double c = cos(0.44), sn = s * sin(0.44);
            const double hx = -(ux * c - uy * sn) * h, hy = -(ux * sn + uy * c) * h;
            fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"%s\"/>\n",
                    px + dx, py + dy, px + dx + hx, py + dy + hy, colour);
        }
    }
    fprintf(f, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"1\" fill=\"%s\"/>\n", px, py, colour);
}
