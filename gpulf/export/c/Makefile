# The gpulf exported renderer.
#
#   make                    gpulf_render, the streaming C99 renderer (no dependencies)
#   make opencl             gpulf_cl, the OpenCL 1.2 host (OpenCL headers and loader: -lOpenCL)
#   make CC=aarch64-linux-gnu-gcc LDFLAGS=-static    a 64-bit Arm binary (e.g. for qemu-aarch64)
#
# CFLAGS may be replaced; FP contraction stays off whatever CFLAGS says (GPULF_CFLAGS): the
# compensated sums must be rounded as written. Never build with -ffast-math.
CC ?= cc
CFLAGS ?= -std=c99 -O3 -Wall -Wextra
GPULF_CFLAGS = -ffp-contract=off
LDFLAGS ?=
OPENCL_CFLAGS ?=
OPENCL_LIBS ?= -lOpenCL

all: gpulf_render

gpulf_render: main.o gpulf_render.o gpulf_io.o
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ main.o gpulf_render.o gpulf_io.o

opencl: gpulf_cl

gpulf_cl: gpulf_cl.o gpulf_render.o gpulf_io.o
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ gpulf_cl.o gpulf_render.o gpulf_io.o $(OPENCL_LIBS)

main.o: main.c gpulf_io.h gpulf_render.h
	$(CC) $(CFLAGS) $(GPULF_CFLAGS) -c -o $@ main.c

gpulf_render.o: gpulf_render.c gpulf_render.h gpulf_taps.h
	$(CC) $(CFLAGS) $(GPULF_CFLAGS) -c -o $@ gpulf_render.c

gpulf_io.o: gpulf_io.c gpulf_io.h gpulf_render.h
	$(CC) $(CFLAGS) $(GPULF_CFLAGS) -c -o $@ gpulf_io.c

gpulf_cl.o: gpulf_cl.c gpulf_cl_tuning.h gpulf_io.h gpulf_render.h
	$(CC) $(CFLAGS) $(GPULF_CFLAGS) $(OPENCL_CFLAGS) -c -o $@ gpulf_cl.c

clean:
	rm -f gpulf_render gpulf_cl *.o

.PHONY: all opencl clean
