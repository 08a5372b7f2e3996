"""Model-zoo tests (a package, so that module names like test_config do not clash with tests/)."""
