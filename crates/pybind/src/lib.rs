//! Python bindings for the Corral simulator (filled in by the Python package work).
