# Stage logs: one line per event to stderr and to <out_dir>/.hydra/<stage>.<session>/<stage>.log
version: 1
formatters:
  simple:
    format: "%(asctime)s %(name)s %(levelname)s: %(message)s"
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stderr
  file:
    class: logging.FileHandler
    formatter: simple
    filename: ${hydra.runtime.output_dir}/.hydra/${hydra.job.name}.${session}/${hydra.job.name}.log
    delay: true
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
