# pbvs-companion in a container (first draft; the "Run as a real service" issue hardens it).
# Build:  docker build -t pbvs-companion .
# Run:    docker run --device /dev/ttyAMA0 --device /dev/video0 -v /etc/pbvs-companion:/etc/pbvs-companion:ro pbvs-companion
FROM python:3.11-slim

RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --create-home --groups dialout,video pbvs

WORKDIR /opt/pbvs-companion
COPY pyproject.toml README.md ./
COPY pbvs_companion ./pbvs_companion
COPY config ./config
RUN python3 -m venv /opt/pbvs-companion/venv && /opt/pbvs-companion/venv/bin/pip install --no-cache-dir .

USER pbvs
ENV PATH=/opt/pbvs-companion/venv/bin:$PATH
ENTRYPOINT ["pbvs-companion"]
CMD ["locate", "--landmark", "26.054807,119.198058,10", "--height-above-landmark", "5", "--tilt", "70", "--azimuth", "45"]
