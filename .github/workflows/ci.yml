# Emulator-backed CI on a GitHub-hosted Ubuntu runner: the test suite, then the paper's results and
# every injected fault as test plans, with the plant emulator and the rig on SocketCAN vcan0.
# The same steps run on any Linux box with the vcan module (README: "emulator-backed CI").
name: ci

on:
  push:
  pull_request:
  workflow_dispatch:

permissions:
  contents: read

concurrency:
  group: ci-${{ github.ref }}
  cancel-in-progress: true

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 45
    steps:
      - uses: actions/checkout@v4

      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"

      - name: SocketCAN vcan0
        run: |
          # The runner's kernel keeps vcan in the extra modules package.
          sudo apt-get update -qq
          sudo apt-get install -y -qq "linux-modules-extra-$(uname -r)"
          sudo modprobe vcan
          sudo ip link add dev vcan0 type vcan
          sudo ip link set up vcan0
          ip -details link show vcan0

      - name: System packages (netns, headless browser, Xvfb)
        run: sudo tools/install-system-deps

      - name: Install
        run: tools/ensure-venv

      - name: Tests (slow ones included; the vcan tests run on vcan0 below)
        run: sudo --preserve-env=PATH ./test -m "not vcan" --junitxml=artifacts/pytest.xml

      - name: SocketCAN system tests
        run: sudo .venv/bin/python -m pytest -m vcan tests/system --junitxml=artifacts/pytest-vcan.xml

      - name: Paper plan on the emulator over vcan0 (lockstep)
        run: >-
          .venv/bin/rig test plans/paper.yaml --target emulator
          --set can.interface=socketcan --set can.channel=vcan0 --set can.bitrate=null
          --out artifacts/runs/paper --junit artifacts/paper.xml --report artifacts/report-paper

      - name: Faults plan on the emulator over vcan0
        if: success() || failure()
        run: >-
          .venv/bin/rig test plans/faults.yaml --target emulator
          --set can.interface=socketcan --set can.channel=vcan0 --set can.bitrate=null
          --out artifacts/runs/faults --junit artifacts/faults.xml --report artifacts/report-faults

      - name: Upload JUnit, reports and logs
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: rig-test-${{ github.run_id }}
          path: artifacts/
          if-no-files-found: warn
