# The manifold A* planner: the only service the router lets put cmd/action.
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/planner.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-planner:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-planner" io.stembot.service="planner"
ENV STEMBOT_SERVICE=planner
HEALTHCHECK --interval=15s --timeout=12s --start-period=120s --retries=3 CMD ["stembot-healthcheck", "planner"]
CMD ["python", "-m", "services.planner"]
