//! Integration tests of the mmntp workspace live in `tests/tests/`.
