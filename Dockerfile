# One image for the three services (simulator, learner, evaluator); docker-compose.yml builds it
# once and runs it next to the official Eclipse Zenoh router image. docs/OPERATIONS.md,
# "Docker compose".
#
#   docker build -t trackshift:local .                                  # CPU torch
#   docker build --build-arg TORCH_INDEX_URL= -t trackshift:local .     # torch from PyPI alone
#
# Two stages: the builder makes a virtual environment with the project's wheel and its
# dependencies in it; the runtime stage copies only that environment, so no pip cache, build
# tree or wheel is left in the image.

FROM python:3.11-slim AS builder

# PyTorch's index of CPU-only wheels: torch==2.13.0 from it is the +cpu build (about 750 MB
# installed). Empty, torch comes from PyPI alone, whose Linux wheel pulls the CUDA libraries
# (several GB more, unused: the services run on CPU).
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

RUN python -m venv /opt/venv

# torch alone first: by far the largest layer and the one that changes least. pip prefers the
# +cpu build of the same version when the index is given.
RUN pip install ${TORCH_INDEX_URL:+--extra-index-url "${TORCH_INDEX_URL}"} torch==2.13.0

WORKDIR /src
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY services ./services
COPY trackshift ./trackshift
# The wheel, then the wheel installed (not the source tree): the environment holds no path
# into /src, which the runtime stage does not have.
RUN pip wheel --no-deps --wheel-dir /wheels . \
    && pip install /wheels/trackshift-*.whl \
    && trackshift --version

FROM python:3.11-slim AS runtime

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MPLCONFIGDIR=/tmp/matplotlib

# The same base image as the builder: the environment's python links resolve here too.
COPY --from=builder /opt/venv /opt/venv

# Not root: the services need no privilege. docker-compose.yml picks the uid/gid at run time so
# that files in the bind-mounted ./runs belong to the host user.
RUN useradd --create-home --uid 1000 trackshift && mkdir -p /runs && chown trackshift: /runs \
    && trackshift --version
USER trackshift
WORKDIR /home/trackshift
VOLUME ["/runs"]

CMD ["trackshift", "--help"]
