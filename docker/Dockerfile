# Kestrel in a container: the bridge, the agent and the tests, CPU only.
#   docker build -f docker/Dockerfile -t kestrel .
#   docker run --rm -it --network host kestrel kestrel bridge      # PX4 SITL ports 14540/14550
#   docker run --rm kestrel python -m pytest -q
#   docker compose -f docker/compose.yaml up --build     # bridge + agent (endurance) + tensorboard
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/kestrel
# PyTorch first, so that the project's `torch` requirement is already met. PyPI's Linux wheel is
# the CUDA build (several GB); the default index here is PyTorch's CPU-only one. For CUDA:
#   docker build --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 ...
# (an empty TORCH_INDEX_URL installs from PyPI's default index).
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
RUN if [ -n "$TORCH_INDEX_URL" ]; then pip install --no-cache-dir torch==2.13.0 --index-url "$TORCH_INDEX_URL"; \
    else pip install --no-cache-dir torch==2.13.0; fi
COPY pyproject.toml README.md ./
# Every package pyproject.toml declares ([tool.setuptools.packages.find]; tests/test_docker_files.py
# checks the list against it): mission.cli imports all four.
COPY mavlink_contract mavlink_contract
COPY sim_bridge sim_bridge
COPY agent agent
COPY mission mission
COPY tests tests
COPY bench bench
COPY tools tools
COPY docs docs
RUN pip install --no-cache-dir -e ".[dev]"
# Warm numba's on-disk cache so the first render does not pay the JIT.
RUN python -c "from sim_bridge.camera import Camera; from sim_bridge.world import World, load_world; w=World(load_world('simple',0),0); Camera().render(w, w.start.position_ned_m, (1.0,0.0,0.0,0.0))"
# Results (kestrel fly/train/endurance write under runs/; compose mounts a volume there).
RUN mkdir -p runs
EXPOSE 14540/udp 14550/udp 6006/tcp
CMD ["kestrel", "bridge"]
