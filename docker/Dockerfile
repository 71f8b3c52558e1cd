# mvhmr-logs, CUDA image (CUDA torch, Ray for --executor ray). Build from the repository root:
#   docker build -f docker/Dockerfile -t mvhmr-logs:cuda .
# Run with --gpus all. Every install step is docker/install.sh (a test runs it outside Docker too).
ARG BASE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu24.04
FROM ${BASE}

RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv libegl1 libgl1 libgomp1 \
 && rm -rf /var/lib/apt/lists/* \
 && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    MVHMR_MODELS_DIR=/opt/mvhmr/models \
    ANNY_CACHE_DIR=/opt/mvhmr/anny-cache \
    PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1
ARG EXTRAS="distributed"
# a mirror where the default index is out of reach (docker/README.md)
ARG TORCH_INDEX=""
ARG PIP_FIND_LINKS=""
COPY pyproject.toml README.md /src/
COPY schemas /src/schemas
COPY mvhmr_logs /src/mvhmr_logs
COPY docker /src/docker
RUN MVHMR_EXTRAS="$EXTRAS" TORCH_INDEX="${TORCH_INDEX}" /src/docker/install.sh cuda \
 && cp /src/docker/smoke.sh /opt/mvhmr/smoke.sh \
 && rm -rf /src /root/.cache \
 && useradd --create-home --uid 1001 mvhmr \
 && chmod -R a+rX /opt/mvhmr

USER mvhmr
WORKDIR /data
ENTRYPOINT ["mvhmr-logs"]
CMD ["--help"]
