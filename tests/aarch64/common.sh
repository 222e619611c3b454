# Sourced by tests/aarch64/build and tests/aarch64/run: what both build, where.
# The cross build's own build directory (deploy/debian/package's too), so that a native
# cargo run beside it never waits for its lock.
export CARGO_TARGET_DIR=target/cross
triple=aarch64-unknown-linux-gnu
# The sans-IO libraries: the code a robot's ARM board runs on every control step.
sans_io=(-p proto -p kinematics -p params -p controller -p plant-sim -p can-bridge --lib --tests)
