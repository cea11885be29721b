# For tests/compose_cluster.rs (container faults): replay's data volume as a small tmpfs, so the
# test can fill it from the host without touching the host's disk.
volumes:
  replay-data:
    driver: local
    driver_opts:
      type: tmpfs
      device: tmpfs
      o: "size=160m"
