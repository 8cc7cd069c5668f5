# SLAM: the fast backend on the CPU image; STEMBOT_SLAM_BACKEND=pin on the GPU image (torch).
# One image per service, FROM the shared runtime (deploy/docker/Dockerfile.runtime):
#   docker build -f deploy/docker/slam.Dockerfile --build-arg BASE_IMAGE=stembot-runtime:cpu -t stembot-slam:cpu .
# BASE_IMAGE is the runtime variant: stembot-runtime:cpu, or stembot-runtime:gpu (compose.gpu.yaml).
ARG BASE_IMAGE=stembot-runtime:cpu
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="stembot-slam" io.stembot.service="slam"
ENV STEMBOT_SERVICE=slam
HEALTHCHECK --interval=15s --timeout=12s --start-period=120s --retries=3 CMD ["stembot-healthcheck", "slam"]
CMD ["python", "-m", "services.slam"]
