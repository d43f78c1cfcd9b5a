"""The integration files of an export folder: ``main.c``, ``bench.c``, ``Makefile``, ``CMakeLists.txt``, ``README.md``."""

from __future__ import annotations

from typing import Any

MAIN_C = """\
/* main.c: the calling pattern of a flight stack, on CSV.
 * Reads rows of {N_MEAS} measurements then {N_REF} references (the order of {P}.h; a header row is skipped),
 * calls {P}_step once per row (one sample) and writes the command row to stdout.
 * Usage: ./main inputs.csv > commands.csv   (stdin without an argument) */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "{P}.h"

#define LINE_MAX_CHARS 8192

int main(int argc, char** argv) {{
    {P}_state state;
    {P}_params params = {P}_default_params; /* gains may change here, between steps */
    {P}_real meas[{PU}_N_MEAS], ref[{PU}_N_REF], cmd[{PU}_N_CMD];
    static char line[LINE_MAX_CHARS];
    FILE* in = argc > 1 ? fopen(argv[1], "r") : stdin;
    long row = 0;
    int i;
    if (!in) {{ perror(argv[1]); return 1; }}
    {P}_init(&state, &params);
    printf("{CMD_HEADER}\\n");
    while (fgets(line, sizeof line, in)) {{
        char* p = line;
        char* end;
        ++row;
        if (row == 1 && strspn(line, "0123456789+-.eE, \\t\\r\\n") != strlen(line)) continue; /* header */
        for (i = 0; i < {PU}_N_MEAS + {PU}_N_REF; ++i) {{
            double v = strtod(p, &end);
            if (end == p) {{ fprintf(stderr, "row %ld: expected %d numbers\\n", row, {PU}_N_MEAS + {PU}_N_REF); return 2; }}
            if (i < {PU}_N_MEAS) meas[i] = ({P}_real)v; else ref[i - {PU}_N_MEAS] = ({P}_real)v;
            p = end;
            while (*p == ',' || *p == ' ' || *p == '\\t') ++p;
        }}
        if ({P}_step(&state, &params, meas, ref, cmd) != 0) {{ fprintf(stderr, "row %ld: step failed\\n", row); return 3; }}
        for (i = 0; i < {PU}_N_CMD; ++i) printf(i ? ",%.17g" : "%.17g", (double)cmd[i]);
        printf("\\n");
    }}
    if (in != stdin) fclose(in);
    return 0;
}}
"""

BENCH_C = """\
/* bench.c: median time of {P}_step per call, over batches of calls (POSIX clock). */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{P}.h"

#define INPUT_SETS 1000

static double now_ns(void) {{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}}

static int by_value(const void* a, const void* b) {{
    double x = *(const double*)a, y = *(const double*)b;
    return (x > y) - (x < y);
}}

int main(int argc, char** argv) {{
    long calls = argc > 1 ? atol(argv[1]) : 100000, batch = argc > 2 ? atol(argv[2]) : 100, batches, b, k;
    static {P}_real meas[INPUT_SETS][{PU}_N_MEAS], ref[INPUT_SETS][{PU}_N_REF];
    {P}_real cmd[{PU}_N_CMD];
    {P}_state state;
    double* times;
    volatile double sink = 0.0;
    int i, j;
    for (j = 0; j < INPUT_SETS; ++j) {{ /* small varying inputs about hover */
        for (i = 0; i < {PU}_N_MEAS; ++i) meas[j][i] = ({P}_real)(0.1 * sin(0.01 * j + i));
        for (i = 0; i < {PU}_N_REF; ++i) ref[j][i] = ({P}_real)(0.1 * cos(0.01 * j + i));
    }}
    batches = calls / batch;
    times = (double*)malloc(sizeof(double) * (size_t)batches); /* the benchmark's, not the controller's */
    if (!times) return 1;
    {P}_init(&state, &{P}_default_params);
    for (b = 0; b < batches; ++b) {{
        double t0 = now_ns();
        for (k = 0; k < batch; ++k) {{
            j = (int)((b * batch + k) % INPUT_SETS);
            {P}_step(&state, &{P}_default_params, meas[j], ref[j], cmd);
        }}
        times[b] = (now_ns() - t0) / (double)batch;
        sink += (double)cmd[0];
        if (b % 100 == 99) {P}_init(&state, &{P}_default_params); /* keep the states bounded */
    }}
    qsort(times, (size_t)batches, sizeof(double), by_value);
    printf("median_ns=%.1f calls=%ld state_bytes=%lu params_bytes=%lu\\n", times[batches / 2], batches * batch,
           (unsigned long)sizeof({P}_state), (unsigned long)sizeof({P}_params));
    free(times);
    return sink != sink; /* NaN: fail */
}}
"""

MAKEFILE = """\
# Builds the controller library, the CSV example and the benchmark.  No other dependency than libm.
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2

all: lib{P}.a main

{P}.o: {P}.c {P}.h
\t$(CC) $(CFLAGS) -c {P}.c -o $@

lib{P}.a: {P}.o
\t$(AR) rcs $@ $^

main: main.c lib{P}.a
\t$(CC) $(CFLAGS) main.c lib{P}.a -o $@ -lm

bench: bench.c {P}.c {P}.h
\t$(CC) -std=c99 -O2 bench.c {P}.c -o $@ -lm

clean:
\trm -f {P}.o lib{P}.a main bench

.PHONY: all clean
"""

CMAKE = """\
cmake_minimum_required(VERSION 3.10)
project({P} C)

add_library({P} STATIC {P}.c)
set_target_properties({P} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_include_directories({P} PUBLIC ${{CMAKE_CURRENT_SOURCE_DIR}})
target_link_libraries({P} PUBLIC m)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options({P} PRIVATE -Wall -Wextra -Werror -pedantic)
endif()

add_executable({P}_main main.c)
target_link_libraries({P}_main PRIVATE {P})
"""


def _fill(template: str, m: dict[str, Any]) -> str:
    p = m["prefix"]
    return template.format(
        P=p,
        PU=p.upper(),
        N_MEAS=m["sizes"]["N_MEAS"],
        N_REF=m["sizes"]["N_REF"],
        CMD_HEADER=",".join(e["name"] for e in m["cmd"]),
    )


def sources(m: dict[str, Any]) -> dict[str, str]:
    """``main.c``, ``bench.c``, ``Makefile`` and ``CMakeLists.txt`` of the export described by ``m``."""
    return {
        "main.c": _fill(MAIN_C, m),
        "bench.c": _fill(BENCH_C, m),
        "Makefile": _fill(MAKEFILE, m),
        "CMakeLists.txt": _fill(CMAKE, m),
    }


def _table(rows: list[dict[str, str]]) -> list[str]:
    out = ["| # | name | unit | meaning |", "|---|---|---|---|"]
    out += [f"| {i} | `{e['name']}` | {e['unit']} | {e['description']} |" for i, e in enumerate(rows)]
    return out


def readme(m: dict[str, Any], cost: dict[str, Any] | None, verification: dict[str, Any] | None) -> str:
    """The folder's README: the interface, the calling pattern (PX4, ROS 2), the cost table and the check."""
    p, real = m["prefix"], m["precision"]
    lines = [
        f"# `{p}`: the sampled `{m['kind']}` controller of study `{m['study']}`",
        "",
        "Generated by `workbench export` from the workbench's symbolic model (CasADi's code generator): C99,",
        f"`{p}_real` = `{real}`, no heap, no mutable globals, libm only.  Default rate {m['rate']:g} Hz (`params.Ts`).",
        "",
        "Build: `make` (or CMake: `add_subdirectory` this folder and link the target `" + p + "`).",
        "`./main inputs.csv > commands.csv` runs the step on rows of measurements and references.",
        "",
        "## Calling it",
        "",
        "```c",
        f'#include "{p}.h"',
        f"static {p}_state state;                      /* owned by the caller: states and work */",
        f"static {p}_params params;                    /* gains and Ts: may change between steps */",
        "",
        "void on_start(void) {",
        f"    params = {p}_default_params;",
        f"    {p}_init(&state, &params);",
        "}",
        "",
        "void on_sample(void) {                       /* every Ts, from the sensor-driven loop */",
        f"    {p}_real meas[{p.upper()}_N_MEAS], ref[{p.upper()}_N_REF], cmd[{p.upper()}_N_CMD];",
        "    /* fill meas from the state estimate and ref from the setpoint generator (orders below) */",
        f"    if ({p}_step(&state, &params, meas, ref, cmd) == 0) {{ /* send cmd to the mixer / ESCs */ }}",
        "}",
        "```",
        "",
        "- **PX4**: in a `ModuleBase`/`ScheduledWorkItem` module scheduled on `vehicle_angular_velocity`",
        "  (or a `px4::WorkQueue` at the rate), `Run()` copies `vehicle_local_position` (z, vz) and",
        "  `vehicle_attitude` / `vehicle_angular_velocity` (Euler angles and rates, in the frame of the",
        "  model) into `meas`, the setpoint into `ref`, calls the step and publishes `cmd` as",
        "  `vehicle_thrust_setpoint` / `vehicle_torque_setpoint` (or, with rotor limits, the four rotor",
        "  thrusts as `actuator_motors` after normalising by `T_max`).  Add the two files to the module's",
        "  `CMakeLists.txt` (`px4_add_module(... SRCS ... " + p + ".c)`).",
        "- **ROS 2**: an `rclcpp::Node` with a wall timer of period `Ts` (or a callback on the odometry",
        "  topic) holds `state` and `params` as members, fills `meas` from `nav_msgs/Odometry`, `ref` from",
        "  the trajectory topic, calls the step and publishes the command; gains map to ROS parameters",
        "  whose callback writes `params` (no regeneration).  `add_library(" + p + " STATIC " + p + ".c)` in the",
        '  package\'s `CMakeLists.txt`, `extern "C"` is in the header.',
        "",
        "Measurements are the plant states of the workbench's model (SI units, angles in rad); run the",
        "step exactly once per sample and hold `cmd` until the next one.",
        "",
        "## meas",
        "",
        *_table(m["meas"]),
        "",
        "## ref",
        "",
        *_table(m["ref"]),
        "",
        "## cmd",
        "",
        *_table(m["cmd"]),
        "",
        "## params",
        "",
        "| field | size | unit | default |",
        "|---|---|---|---|",
        *(f"| `{q['name']}` | {q['size']} | {q['unit']} | {', '.join(f'{v:.17g}' for v in q['value'])} |" for q in m["params"]),
        "",
    ]
    if cost is not None:
        ops = cost["operations"]
        lines += [
            "## Cost of one step",
            "",
            "| quantity | value |",
            "|---|---|",
            f"| median time per call (this CPU, {cost['calls']:.0e} calls, `bench.c`, -O2) | {cost['median_us']:.2f} µs |",
            *(f"| operations: {kind} | {n} |" for kind, n in ops.items()),
            f"| stack of `{p}_step` (gcc -fstack-usage, -O2) | {cost['stack_bytes']} B |",
            f"| `{p}_state` (caller-owned) | {cost['state_bytes']} B |",
            f"| `{p}_params` (caller-owned) | {cost['params_bytes']} B |",
            f"| code (.text) / read-only data (.rodata) | {cost['text_bytes']} B / {cost['rodata_bytes']} B |",
            f"| writable static data (.data + .bss) | {cost['data_bss_bytes']} B |",
            f"| **estimate**: 216 MHz Cortex-M7, double-precision FPU | ~{cost['m7_estimate_us']:.0f} µs |",
            "",
            "The Cortex-M7 figure is an **estimate**, not a measurement: cycles per operation assumed as",
            "add/mul 1, div and sqrt 30 (VDIV.F64/VSQRT.F64), exp/log/pow and trigonometric libm calls 150,",
            "compare/select 2, times 1.5 for loads, stores and calls; code and data in TCM (no cache misses).",
            "The operation counts are CasADi's instruction list of the step (what the generated C evaluates).",
            "",
        ]
    if verification is not None:
        lines += [
            "## Software-in-the-loop check",
            "",
            f"Against `workbench simulate` of the study at {m['rate']:g} Hz, the workbench's plant closed by this C step",
            f"({verification['duration']:g} s): worst relative difference of the Table 1 metrics "
            f"{verification['metrics']:.3g}, of the requirements {verification['requirements']:.3g} "
            f"(`{verification['worst_requirement']}`), of the command trajectories {verification['commands']:.3g} "
            f"(`{verification['worst_command']}`).  Sanitizer run (address, undefined): "
            f"{'clean' if verification['sanitizer_clean'] else 'FAILED'}.",
            "",
        ]
    return "\n".join(lines)
