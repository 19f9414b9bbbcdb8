# One image for the server and the workers (docker-compose.yml runs both from it).
#   docker build -t autorl .                                      # CPU torch
#   docker build -t autorl --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu124 .
FROM python:3.11-slim

# EGL from Mesa: offscreen MuJoCo rendering for `autorl video` (software, no GPU needed).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri \
    && rm -rf /var/lib/apt/lists/*

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 MUJOCO_GL=egl

# torch first, from the index of the build wanted (CPU by default: an unpinned torch from the
# default index is a multi-GB CUDA build).
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN pip install --index-url "$TORCH_INDEX" "torch==${TORCH_VERSION}"

WORKDIR /opt/autorl
COPY . .
RUN pip install ".[server,worker,report]"

RUN useradd --create-home autorl
USER autorl
WORKDIR /home/autorl
EXPOSE 8765
CMD ["autorl", "--help"]
