/* SPDX-License-Identifier: MIT */
/* Symbol visibility: the library is built with hidden visibility; RIGCAL_API marks the public API. */
#ifndef RIGCAL_EXPORT_H
#define RIGCAL_EXPORT_H

#if defined(RIGCAL_STATIC)
#define RIGCAL_API
#elif defined(__GNUC__) || defined(__clang__)
#define RIGCAL_API __attribute__((visibility("default")))
#else
#define RIGCAL_API
#endif

#endif
