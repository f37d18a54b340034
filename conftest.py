"""Root pytest configuration: loads the BHR integration-test fixtures for every test folder."""

pytest_plugins = ["bhr_ws.testing"]
