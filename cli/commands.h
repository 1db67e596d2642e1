/* Subcommands of the `facet` tool. Each takes argv with argv[0] = its own
 * name, parses it with cli/args.h, prints errors as one line on stderr
 * ("facet NAME: ...") and returns the exit status of enum facet_exit
 * (0 ok, 1 failure, 2 usage, 3 daemon unreachable, 4 busy, 5 aborted). */
#ifndef FACET_CLI_COMMANDS_H
#define FACET_CLI_COMMANDS_H

int facet_cmd_eval(int argc, char **argv);
int facet_cmd_render(int argc, char **argv);
int facet_cmd_fit(int argc, char **argv);
int facet_cmd_record(int argc, char **argv);
int facet_cmd_measure(int argc, char **argv);
int facet_cmd_status(int argc, char **argv);
int facet_cmd_abort(int argc, char **argv);
int facet_cmd_lights(int argc, char **argv);
int facet_cmd_reload(int argc, char **argv);
int facet_cmd_calibrate(int argc, char **argv);
int facet_cmd_config(int argc, char **argv);
int facet_cmd_history(int argc, char **argv);   /* cmd_history.c (archive) */
int facet_cmd_show(int argc, char **argv);

#endif
