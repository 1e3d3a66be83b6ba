# Loads ops/grafana/dashboards/*.json. Point Grafana's provisioning path at ops/grafana/provisioning
# and set PICKFLEET_DASHBOARDS to the absolute path of ops/grafana/dashboards.
apiVersion: 1
providers:
  - name: pickfleet
    folder: pickfleet
    type: file
    options:
      path: ${PICKFLEET_DASHBOARDS}
