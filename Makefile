# Convenience targets. The two commands of the README do not need make.
#   make wheels      wheelhouse of every runtime dependency, so images build on an offline rig
#   make images      the CPU images of every service (builds the base image first if needed)
#   make gpu-images  the GPU variants of slam and the segmenter
WHEELS ?= deploy/wheels
BASE_IMAGE ?= stembot-base:bookworm
PY ?= python3

.PHONY: wheels base-image images gpu-images credentials

wheels:
	deploy/make-wheels.sh $(WHEELS)

base-image:
	deploy/build-base-image.sh $(BASE_IMAGE)

images: base-image wheels
	BASE_IMAGE=$(BASE_IMAGE) docker compose --profile sim build

gpu-images: base-image
	deploy/make-wheels.sh $(WHEELS) gpu
	BASE_IMAGE=$(BASE_IMAGE) STEMBOT_VARIANT=gpu docker compose --profile perception build slam segmenter

credentials:
	deploy/zenoh/make-credentials.sh
