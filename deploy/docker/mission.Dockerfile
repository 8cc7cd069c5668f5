# The mission supervisor of the sim profile (an operator on a laptop): `stembot demo --attach` against the stack;
# its one-shot sibling mission-setup writes the services' mission settings (`stembot demo --write-env`).
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/mission.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-mission:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-mission" io.stembot.service="mission"
ENV STEMBOT_SERVICE=mission

CMD ["stembot", "demo", "--attach", "-e", "tcp/router:7447"]
