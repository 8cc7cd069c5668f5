# The robot-side bridge: serial link to the Nano and the D405 camera; with STEMBOT_BRIDGE_MODE=sim it hosts
# the simulated robot instead (compose service `sim`).
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/bridge.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-bridge:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-bridge" io.stembot.service="bridge"
ENV STEMBOT_SERVICE=bridge
HEALTHCHECK --interval=15s --timeout=12s --start-period=60s --retries=3 CMD ["stembot-healthcheck", "bridge"]
CMD ["python", "-m", "services.bridge"]
