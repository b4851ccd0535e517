# The embedded default in a container: Python 3.11 (the ROS 2 Jazzy PyPI wheels are cp311),
# everything else from requirements.txt. Build from the repository root:
#   docker build -f docker/Dockerfile -t realworld-rl .
#   docker run --rm -it --shm-size=1g realworld-rl make run
# --shm-size: Fast DDS carries camera frames through shared memory (16 MB segments per node).
# For the real robot add --device /dev/video0 --device /dev/ttyACM0 and --network host, and keep the stop
# at hand in a second terminal:
#   docker exec -it <container> tools/with_env ros2run graph_common estop --ros-args -r __ns:=/realant
FROM python:3.11-slim-bookworm

RUN apt-get update \
    && apt-get install -y --no-install-recommends make git libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /work/realworld-rl
COPY requirements.txt Makefile ./
COPY tools tools
COPY src src
COPY ws ws
RUN make setup PYTHON=python3.11

COPY . .
CMD ["make", "run"]
