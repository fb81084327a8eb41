"""Tests of the MuJoCo simulator (sim/)."""
