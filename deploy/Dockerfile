# The training service's image: Ray, the CPU build of torch, and this package with its CLI.
#   docker build -f deploy/Dockerfile -t uav-swarm:0.1.0 .
#   docker build -f deploy/Dockerfile --build-arg BASE=rayproject/ray:2.61.0-py311-gpu \
#       --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128 -t uav-swarm:0.1.0-gpu .
# The Ray version of the base image must equal the one pyproject.toml pins (clients and
# clusters of different Ray versions refuse each other).
ARG BASE=rayproject/ray:2.61.0-py311-cpu
FROM ${BASE}

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
WORKDIR /home/ray/uav-swarm
RUN pip install --no-cache-dir --index-url ${TORCH_INDEX} torch==2.13.0
COPY --chown=ray:users pyproject.toml README.md ./
COPY --chown=ray:users envs ./envs
COPY --chown=ray:users agents ./agents
COPY --chown=ray:users services ./services
RUN pip install --no-cache-dir '.[export]'

# Runs land here; mount a volume (or a PVC in KubeRay) to keep them.
RUN mkdir -p /home/ray/runs
WORKDIR /home/ray
CMD ["swarm", "train", "--preset", "paper-maddpg", "--out", "/home/ray/runs/paper-maddpg"]
