/* SPDX-License-Identifier: MIT */
/* A small SVG writer for the plots of rigcal validate: panels with linear or log axes, lines,
 * markers, arrows and text. */
#ifndef RIGCAL_SVG_H
#define RIGCAL_SVG_H

#include <stdio.h>

/* A plotting panel: the data window (x0..x1, y0..y1; log axes take log10 of the data) mapped to
 * the pixel box (left, top, width, height) of the drawing, y up unless `y_down`. */
typedef struct {
    double left, top, width, height;
    double x0, x1, y0, y1;
    int log_x, log_y, y_down;
} svg_panel_t;

/* Opens the document (width x height px, white background). */
void svg_begin(FILE *f, double width, double height);
void svg_end(FILE *f);

/* Drawing coordinates of the data point (x, y) in `p`. */
void svg_map(const svg_panel_t *p, double x, double y, double *px, double *py);

/* The panel's frame, its title, axis labels and tick labels (decades for log axes, five
 * steps for linear ones). */
void svg_axes(FILE *f, const svg_panel_t *p, const char *title, const char *x_label,
              const char *y_label);

/* A polyline through n data points (NaN points are skipped), dashed when `dashed`. */
void svg_polyline(FILE *f, const svg_panel_t *p, const double *x, const double *y, int n,
                  const char *colour, int dashed);

/* A marker at a data point: filled circle (`filled`) or open square. */
void svg_marker(FILE *f, const svg_panel_t *p, double x, double y, const char *colour, int filled);

/* An arrow from data point (x, y) by the drawing offset (dx, dy) px. */
void svg_arrow(FILE *f, const svg_panel_t *p, double x, double y, double dx, double dy,
               const char *colour);

/* Text at drawing coordinates (XML-escaped), `anchor` "start", "middle" or "end". */
void svg_text(FILE *f, double x, double y, const char *anchor, const char *colour,
              const char *text);

#endif
