# The a3cqp image: the very same install as the README's (deploy/install.sh), in /opt/a3cqp/.venv.
#   docker build -f deploy/Dockerfile -t a3cqp:latest .
#   docker run --rm a3cqp:latest --help
FROM python:3.11-slim
WORKDIR /opt/a3cqp
COPY . .
# A checkout's own .venv and runs/ must not leak into the image (its venv points at the host's
# Python); the install then builds the environment from scratch.
RUN rm -rf .venv runs && PYTHON=python3.11 deploy/install.sh && mkdir -p runs
ENV PATH=/opt/a3cqp/.venv/bin:$PATH PYTHONUNBUFFERED=1
EXPOSE 7447
ENTRYPOINT ["/opt/a3cqp/.venv/bin/a3cqp"]
CMD ["--help"]
