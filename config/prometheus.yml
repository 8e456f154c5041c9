# Prometheus scrape configuration for aemc-server's /metrics (docs/config-server.md, "Metrics
# and health"). The daemon serves it when its config has "metrics": {"listen":
# "127.0.0.1:9464"} or it runs with --metrics 127.0.0.1:9464. Try it:
#   prometheus --config.file=config/prometheus.yml
# or add the job below to an existing prometheus.yml. One target per daemon; the plant id is a
# label of every per-plant series, the worker index of the connection ones.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: aemc-server
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9464"]
        labels:
          site: lab
