# The biped-a3c image: no base image. deploy/build-image stages the release
# `biped` binary and the shared libraries `ldd` says it loads into rootfs/,
# with an /etc/passwd naming the non-root user 10001.
FROM scratch
COPY rootfs/ /
# writable/ holds the empty runs/ and tmp/: copied this way they are owned by
# the user (a named volume on /runs starts with this ownership)
COPY --chown=10001:10001 writable/ /
USER 10001:10001
WORKDIR /runs
ENV RAYON_NUM_THREADS=1 RUST_BACKTRACE=0
EXPOSE 7447
ENTRYPOINT ["/biped"]
CMD ["--help"]
