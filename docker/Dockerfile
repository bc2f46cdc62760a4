# Debian image with the same pinned requirements as the local set-up.
# Build from the repository root:  docker build -f docker/Dockerfile -t fenicsfiber .
FROM python:3.12-slim-bookworm

# libgl/libegl/libxrender for VTK's off-screen rendering (pyvista), make for the entry point.
RUN apt-get update \
 && apt-get install -y --no-install-recommends make libgl1 libegl1 libxrender1 libglu1-mesa libxcursor1 libxft2 libxinerama1 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/fenicsfiber
COPY requirements.lock pyproject.toml README.md Makefile ./
COPY scripts scripts
COPY fenicsfiber fenicsfiber
COPY demos demos
COPY tests tests
COPY benchmarks benchmarks
COPY meshes meshes
RUN bash scripts/setup-env.sh

ENV VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow OMP_NUM_THREADS=1
CMD ["make", "demo"]
