# One image for every formation service: `formation router|coordinator|logger|robot ...`.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY formation_lib ./formation_lib
COPY services ./services
COPY examples ./examples
COPY zenoh ./zenoh
RUN pip install --no-cache-dir .
ENTRYPOINT ["formation"]
