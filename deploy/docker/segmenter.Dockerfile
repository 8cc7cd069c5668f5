# The segmenter: camera/rgbd in, semantics/labels out (swap it with SEGMENTER_IMAGE, docs/deployment.md).
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/segmenter.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-segmenter:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-segmenter" io.stembot.service="segmenter"
ENV STEMBOT_SERVICE=segmenter
HEALTHCHECK --interval=15s --timeout=12s --start-period=120s --retries=3 CMD ["stembot-healthcheck", "segmenter"]
CMD ["python", "-m", "services.semantics.segmenter"]
