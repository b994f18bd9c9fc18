# The BlueOS extension:
#   docker buildx build --platform linux/arm64,linux/arm/v7 --build-arg REPOSITORY=OWNER/NAME -f blueos/Dockerfile .
# The build stage cross-compiles on the build machine (.ci/cross) and assembles the root
# directory (blueos/rootfs.sh); the image holds that and the base's glibc, nothing else.
FROM --platform=$BUILDPLATFORM rust:1.95-bookworm AS build
ARG TARGETARCH
RUN apt-get update && apt-get install -y --no-install-recommends \
      gcc-aarch64-linux-gnu gcc-arm-linux-gnueabihf libc6-dev-arm64-cross libc6-dev-armhf-cross \
      python3-pip npm && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN case "$TARGETARCH" in \
      arm64) target=aarch64-unknown-linux-gnu ;; \
      arm) target=armv7-unknown-linux-gnueabihf ;; \
      amd64) target=x86_64-unknown-linux-gnu ;; \
      *) echo "no build for $TARGETARCH" >&2; exit 1 ;; \
    esac \
 && .ci/cross build "$target" \
 && blueos/rootfs.sh "$target" "target/$target/release/oislam" /rootfs

FROM debian:bookworm-slim
# Where the sources are published (owner/name on GitHub), for BlueOS's readme and links.
ARG REPOSITORY
COPY --from=build /rootfs/ /
EXPOSE 8095/tcp
ENTRYPOINT ["/opt/oislam/bin/start"]

LABEL version="0.1.0"
LABEL type="device-integration"
LABEL tags='["positioning", "navigation", "sonar", "slam"]'
LABEL authors='[{"name": "oislam developers", "email": ""}]'
LABEL company='{"about": "Overhead-image-aided sonar SLAM for the BlueROV2", "name": "oislam", "email": ""}'
LABEL readme="https://raw.githubusercontent.com/${REPOSITORY}/{tag}/README.md"
LABEL links="{\"source\": \"https://github.com/${REPOSITORY}\", \"documentation\": \"https://github.com/${REPOSITORY}/blob/{tag}/README.md\"}"
LABEL requirements="core >= 1.1"
LABEL permissions='{"NetworkMode": "host", "HostConfig": {"NetworkMode": "host", "Binds": ["/usr/blueos/extensions/oislam:/usr/blueos/extensions/oislam"]}}'
