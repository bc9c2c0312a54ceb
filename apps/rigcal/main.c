/* SPDX-License-Identifier: MIT */
/* rigcal: the command-line program. Dispatches to one command per verb. */
#include <stdio.h>
#include <string.h>

#include "cli.h"

static const cli_command_t *const commands[] = {
    &cli_cmd_detect,
    &cli_cmd_calibrate,
    &cli_cmd_render,
    &cli_cmd_export,
    &cli_cmd_stereo,
    &cli_cmd_record,
    &cli_cmd_triangulate,
    &cli_cmd_validate,
};
#define N_COMMANDS (sizeof commands / sizeof commands[0])

static void usage(FILE *out)
{
    fprintf(out, "usage: rigcal COMMAND [OPTIONS] [ARGS]\n"
                 "       rigcal COMMAND --help\n\n"
                 "Calibrates camera rigs from photos of a planar target of circles.\n\n"
                 "commands:\n");
    for (size_t i = 0; i < N_COMMANDS; i++)
        fprintf(out, "  %-12s %s\n", commands[i]->name, commands[i]->summary);
    fprintf(out, "\nexit status:\n"
                 "  0  done (detect: the target was found in every image)\n"
                 "  1  ran, but not everything was found or solved\n"
                 "  2  bad command line\n"
                 "  3  an input could not be read or is malformed\n"
                 "  4  the work itself failed (degenerate data, no convergence, I/O)\n");
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return CLI_EXIT_USAGE;
    }
    const char *verb = argv[1];
    if (!strcmp(verb, "--help") || !strcmp(verb, "-h") || !strcmp(verb, "help")) {
        usage(stdout);
        return CLI_EXIT_OK;
    }
    for (size_t i = 0; i < N_COMMANDS; i++) {
        if (!strcmp(verb, commands[i]->name)) {
            /* The command sees argv[0] = its name, like a program of its own. */
            return commands[i]->run(argc - 1, argv + 1);
        }
    }
    fprintf(stderr, "rigcal: unknown command '%s' (see 'rigcal --help')\n", verb);
    return CLI_EXIT_USAGE;
}
