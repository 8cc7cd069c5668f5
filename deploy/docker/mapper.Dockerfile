# The semantic OcTree mapper: map/delta stream and the map/snapshot queryable.
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/mapper.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-mapper:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-mapper" io.stembot.service="mapper"
ENV STEMBOT_SERVICE=mapper
HEALTHCHECK --interval=15s --timeout=12s --start-period=120s --retries=3 CMD ["stembot-healthcheck", "mapper"]
CMD ["python", "-m", "services.semantics.mapper"]
