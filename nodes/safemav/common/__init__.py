"""Shared pure code: parameters, quaternion math, vehicle and motor models."""
