"""Test doubles and readers the tests share; never imported by the packages."""
