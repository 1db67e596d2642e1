/* Guest program for the VM tier: watches gpio-sim's sysfs `value`
 * attributes while a light sequence runs and checks what the kernel saw:
 * never two LEDs on at once, LEDs switched on in the configured order,
 * all off at the end. Independent of facet: it reads only sysfs.
 *
 *   vm_gpiowatch [-p] [-c CYCLES] -o ORDER -s STOPFILE [-t SECONDS] VALUE[:al]...
 *     VALUE    /sys/devices/platform/gpio-sim.N/gpiochipM/sim_gpioK/value
 *              of light i (i = position on the command line); ":al" when
 *              the light is active low (physical 0 = LED on)
 *     -o       expected order of light indices within one cycle, e.g. 0,1,2,3
 *     -c       exact number of cycles expected (default: any number >= 1)
 *     -p       the sequence may stop anywhere (SIGTERM, camera failure):
 *              what was seen must be a non-empty prefix of ORDER repeated
 *     -s       sampling ends once this file exists
 *     -t       give up after this many seconds (default 60)
 *
 * A snapshot is accepted only when two consecutive scans of all lines
 * agree: a single scan is not atomic and could see the old LED still on
 * and the new one already on across a clean off-then-on switch. */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "common/parse.h"

#define MAX_LINES 64
#define MAX_EVENTS 100000

struct line {
	int fd;
	int active_low;
};

static struct line lines[MAX_LINES];
static int n_lines;
static int on_events[MAX_EVENTS];
static int n_on_events;

static double now_s(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* Bit i set when light i is lit (active_low honoured). -1 on read error. */
static long long scan(void)
{
	long long bits = 0;
	int i;

	for (i = 0; i < n_lines; i++) {
		char c[4];

		if (pread(lines[i].fd, c, sizeof(c), 0) < 1 || (c[0] != '0' && c[0] != '1'))
			return -1;
		if ((c[0] == '1') != (lines[i].active_low != 0))
			bits |= 1LL << i;
	}
	return bits;
}

static int parse_order(const char *s, int *order, int max)
{
	char buf[512], *save = NULL, *tok;
	int n = 0;

	if (strlen(s) >= sizeof(buf))
		return -1;
	strcpy(buf, s);
	for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
		long v;

		if (n == max || facet_parse_long(tok, &v) < 0 || v < 0 || v >= MAX_LINES)
			return -1;
		order[n++] = (int)v;
	}
	return n;
}

static int open_lines(char **paths, int n)
{
	int i;

	for (i = 0; i < n && i < MAX_LINES; i++) {
		char *colon = strrchr(paths[i], ':');

		lines[i].active_low = colon && !strcmp(colon, ":al");
		if (lines[i].active_low)
			*colon = '\0';
		lines[i].fd = open(paths[i], O_RDONLY | O_CLOEXEC);
		if (lines[i].fd < 0) {
			fprintf(stderr, "WATCH FAIL: %s: %s\n", paths[i], strerror(errno));
			return -1;
		}
	}
	n_lines = i;
	return 0;
}

static int popcount(long long v)
{
	return __builtin_popcountll((unsigned long long)v);
}

static void print_state(double t, long long bits)
{
	int i;

	printf("WATCH %.4f ", t);
	for (i = 0; i < n_lines; i++)
		putchar(bits >> i & 1 ? '1' : '0');
	putchar('\n');
}

/* Samples until stopfile exists; returns the last accepted state, or -1. */
static long long sample(const char *stopfile, double timeout_s, int *max_on, long *n_snap)
{
	double t0 = now_s();
	long long last = -2, a, b;
	long iter = 0;

	*max_on = 0;
	*n_snap = 0;
	for (;;) {
		if (++iter % 64 == 0) {
			if (access(stopfile, F_OK) == 0)
				break;
			if (now_s() - t0 > timeout_s) {
				printf("WATCH FAIL: no stop file after %.0f s\n", timeout_s);
				return -1;
			}
		}
		a = scan();
		b = scan();
		if (a < 0 || b < 0) {
			printf("WATCH FAIL: reading a value attribute failed\n");
			return -1;
		}
		if (a != b)
			continue;
		(*n_snap)++;
		if (a == last)
			continue;
		print_state(now_s() - t0, a);
		if (popcount(a) > *max_on)
			*max_on = popcount(a);
		if (popcount(a) == 1 && n_on_events < MAX_EVENTS)
			on_events[n_on_events++] = __builtin_ctzll((unsigned long long)a);
		last = a;
	}
	return last;
}

/* The on-events must be ORDER repeated (whole cycles unless prefix_ok). */
static int check_order(const int *order, int n_order, int prefix_ok, int cycles)
{
	int i;

	if (n_on_events == 0) {
		printf("WATCH FAIL: no LED was ever seen on\n");
		return -1;
	}
	for (i = 0; i < n_on_events; i++) {
		if (on_events[i] != order[i % n_order]) {
			printf("WATCH FAIL: switch-on %d was light %d, expected light %d\n", i,
			       on_events[i], order[i % n_order]);
			return -1;
		}
	}
	if (!prefix_ok && n_on_events % n_order) {
		printf("WATCH FAIL: %d switch-ons is not a whole number of %d-light cycles\n",
		       n_on_events, n_order);
		return -1;
	}
	if (cycles > 0 && n_on_events != cycles * n_order) {
		printf("WATCH FAIL: %d switch-ons, expected %d cycles of %d\n", n_on_events, cycles,
		       n_order);
		return -1;
	}
	return 0;
}

int main(int argc, char **argv)
{
	int order[MAX_LINES], n_order = -1, prefix_ok = 0, cycles = 0, max_on, opt;
	const char *stopfile = NULL;
	double timeout_s = 60;
	long long last;
	long n_snap, v;

	while ((opt = getopt(argc, argv, "pc:o:s:t:")) != -1) {
		switch (opt) {
		case 'p': prefix_ok = 1; break;
		case 'c':
			if (facet_parse_long(optarg, &v) < 0 || v < 1 || v > 1000)
				return 2;
			cycles = (int)v;
			break;
		case 'o': n_order = parse_order(optarg, order, MAX_LINES); break;
		case 's': stopfile = optarg; break;
		case 't':
			if (facet_parse_long(optarg, &v) < 0 || v < 1 || v > 3600)
				return 2;
			timeout_s = (double)v;
			break;
		default: return 2;
		}
	}
	if (n_order <= 0 || !stopfile || optind >= argc || argc - optind > MAX_LINES) {
		fprintf(stderr, "usage: vm_gpiowatch [-p] [-c N] -o ORDER -s STOPFILE VALUE[:al]...\n");
		return 2;
	}
	if (open_lines(argv + optind, argc - optind) < 0)
		return 1;
	setvbuf(stdout, NULL, _IOLBF, 0);
	last = sample(stopfile, timeout_s, &max_on, &n_snap);
	if (last < 0)
		return 1;
	if (max_on > 1) {
		printf("WATCH FAIL: %d LEDs were on at the same time\n", max_on);
		return 1;
	}
	if (check_order(order, n_order, prefix_ok, cycles) < 0)
		return 1;
	if (last != 0) {
		printf("WATCH FAIL: not all LEDs off at the end\n");
		return 1;
	}
	printf("WATCH ok: %d switch-ons in order, at most %d on, all off at the end, %ld snapshots\n",
	       n_on_events, max_on, n_snap);
	return 0;
}
