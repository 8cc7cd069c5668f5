"""A stand-in service for the launcher's signal tests: takes the launcher's flags, sleeps."""

import time

if __name__ == "__main__":
    time.sleep(120)
