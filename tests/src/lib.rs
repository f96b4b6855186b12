//! End-to-end test support: the tests live in `tests/tests/` and run the built binaries.
