# The Zenoh router of the rig: user/password authentication and the access control of deploy/zenoh/router.json5
# (its dictionary, deploy/zenoh/secrets/credentials.txt, is mounted by compose, never baked in).
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/router.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-router:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-router" io.stembot.service="router"
ENV STEMBOT_SERVICE=router
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 CMD ["stembot-healthcheck", "--tcp", "7447"]
WORKDIR /opt/stembot
CMD ["stembot", "router", "--zenoh-config", "/etc/stembot/zenoh/router.json5"]
