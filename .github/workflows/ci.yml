# The same two lanes as .ci/run: ./scripts/test runs the host lane, then the vcan lane on real SocketCAN.
#
# The job runs in Debian 12 (the distribution of the build machines, whose packages scripts/vcan-run
# installs: qemu-system-x86, busybox-static and Debian's kernel for the guest), privileged, with the
# runner's kernel modules mounted: where `modprobe vcan` works on the runner's kernel, the vcan lane runs
# on the runner itself; otherwise scripts/vcan-run boots a QEMU guest whose kernel has vcan (KVM if the
# runner exposes it, TCG otherwise). Nothing here needs a secret or sends traffic beyond the package
# mirrors: the guest has no network card, udp_multicast stays in a private network namespace.
name: ci
on:
  push:
  pull_request:
permissions:
  contents: read
jobs:
  test:
    runs-on: ubuntu-24.04
    timeout-minutes: 60
    container:
      image: debian:bookworm
      options: --privileged
      volumes:
        - /lib/modules:/lib/modules:ro
    steps:
      - name: the build machines' tools (Python 3.11, a C compiler, iproute2, git)
        run: |
          apt-get update -q
          DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
            python3 python3-venv python3-dev gcc make libc6-dev iproute2 kmod util-linux git ca-certificates
      - uses: actions/checkout@v4
      - name: vcan on the runner's kernel, if it has the module
        run: |
          if modprobe vcan 2>/dev/null; then
            echo "vcan lane: on the runner (its kernel has vcan)"
          else
            echo "vcan lane: the runner's kernel has no vcan module; scripts/vcan-run will boot a QEMU guest"
          fi
      - name: tests, both lanes (README's test command, as .ci/run calls it)
        run: ./scripts/test
