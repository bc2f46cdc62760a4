# Debian image with the same pinned requirements as the local set-up.
# Build from the repository root:  docker build -f docker/Dockerfile -t fenicsfiber .
# BASE: any Debian-based image with Python >= 3.12 and its headers (the official
# python image by default; a local base for an offline check).
ARG BASE=python:3.12-slim-bookworm
FROM ${BASE}

# libgl/libegl/libxrender/... for VTK's off-screen rendering (pyvista); libgomp1 for gmsh;
# gcc + libc6-dev + the Python headers for the FFCx JIT (it compiles C against Python.h
# at run time: the official python image carries the headers, Debian's python3 needs
# python3-dev); make for the entry point.
RUN headers=$(python3 -c 'import os, sysconfig; print("" if os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")) else "python3-dev")') \
 && apt-get update \
 && apt-get install -y --no-install-recommends make gcc libc6-dev libgomp1 $headers \
      libgl1 libegl1 libxrender1 libglu1-mesa libxcursor1 libxft2 libxinerama1 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/fenicsfiber
COPY requirements.lock pyproject.toml README.md Makefile ./
COPY scripts scripts
COPY fenicsfiber fenicsfiber
COPY demos demos
COPY tests tests
COPY benchmarks benchmarks
COPY meshes meshes
COPY docs docs
RUN bash scripts/setup-env.sh

# one numba thread per MPI rank; caches inside the image, warmed below, so that the
# first fiber run does not compile the network kernels (about a minute)
ENV VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 \
    XDG_CACHE_HOME=/opt/fenicsfiber/.cache FENICSFIBER_CACHE=/opt/fenicsfiber/.cache/fenicsfiber
RUN .venv/bin/fenicsfiber networks compile \
 && .venv/bin/fenicsfiber run demos/continuum_sweep.toml --quiet --set loading.steps=1 \
      --set output.xdmf=false --set output.pictures=false --set "output.directory='/tmp/warm'" \
 && rm -rf /tmp/warm && chmod -R a+rwX /opt/fenicsfiber/.cache

# Results: mount a folder on /opt/fenicsfiber/results and run as yourself, e.g.
#   docker run --rm --user "$(id -u):$(id -g)" -v "$PWD/results:/opt/fenicsfiber/results" fenicsfiber
CMD ["make", "demo"]
