openapi: 3.1.0
info:
  title: Sextant
  summary: 6D object pose estimation over HTTP
  description: Send an RGB image (optionally aligned depth) and camera intrinsics; get each detected object's
    pose (camera-from-object rotation, translation in metres), confidence and per-stage timings. Errors
    are RFC 9457 problem documents.
  version: 0.1.0
paths:
  /v1/pose:
    post:
      tags:
      - pose
      summary: Estimate the 6D poses of the objects in an image
      operationId: estimate_pose_v1_pose_post
      requestBody:
        content:
          multipart/form-data:
            schema:
              properties:
                rgb:
                  type: string
                  format: binary
                  description: PNG or JPEG, 8-bit
                depth:
                  type: string
                  format: binary
                  description: 16-bit PNG in depth units, or float32 .npy in metres
                camera:
                  type: string
                  description: 'JSON: {"fx", "fy", "cx", "cy", optional "depth_scale" (mm/unit)}'
                pipeline:
                  type: string
                objects:
                  type: string
                  description: comma-separated ids or names
                min_confidence:
                  type: number
                  maximum: 1.0
                  minimum: 0.0
                max_detections:
                  type: integer
                  minimum: 1.0
                refine:
                  type: string
                  enum:
                  - none
                  - icp
                  description: 'unset: the pipeline''s default refine (GET /v1/models)'
                timeout_ms:
                  type: integer
                  minimum: 1.0
                boxes:
                  type: string
                  description: 'JSON list of detections to use instead of the detector''s: [{"bbox_xyxy":
                    [x0, y0, x1, y1], "object": id or name}]'
                size_m:
                  type: number
                  maximum: 100.0
                  exclusiveMinimum: 0.0
              type: object
              required:
              - rgb
              - camera
          application/json:
            schema:
              $ref: '#/components/schemas/PoseRequestJSON'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PoseResponse'
        '400':
          description: unreadable image, bad camera, depth of another size, refused URL
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: missing or wrong API key (when keys are configured)
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: unknown pipeline
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: the body did not arrive within http.body_timeout_s
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: body or image too large
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: unsupported media type
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: validation failed
          content: &id001
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: a queue or the decode budget is full, the models are still warming up, or the server
            is stopping (see Retry-After)
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: deadline exceeded
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /v1/pose/render:
    post:
      tags:
      - pose
      summary: Draw the estimated poses (cuboid, axes, label) onto the image
      operationId: render_pose_v1_pose_render_post
      requestBody:
        content:
          multipart/form-data:
            schema:
              properties:
                rgb:
                  type: string
                  format: binary
                  description: PNG or JPEG, 8-bit
                depth:
                  type: string
                  format: binary
                  description: 16-bit PNG in depth units, or float32 .npy in metres
                camera:
                  type: string
                  description: 'JSON: {"fx", "fy", "cx", "cy", optional "depth_scale" (mm/unit)}'
                pipeline:
                  type: string
                objects:
                  type: string
                  description: comma-separated ids or names
                min_confidence:
                  type: number
                  maximum: 1.0
                  minimum: 0.0
                max_detections:
                  type: integer
                  minimum: 1.0
                refine:
                  type: string
                  enum:
                  - none
                  - icp
                  description: 'unset: the pipeline''s default refine (GET /v1/models)'
                timeout_ms:
                  type: integer
                  minimum: 1.0
                boxes:
                  type: string
                  description: 'JSON list of detections to use instead of the detector''s: [{"bbox_xyxy":
                    [x0, y0, x1, y1], "object": id or name}]'
                size_m:
                  type: number
                  maximum: 100.0
                  exclusiveMinimum: 0.0
              type: object
              required:
              - rgb
              - camera
          application/json:
            schema:
              $ref: '#/components/schemas/PoseRequestJSON'
        required: true
      responses:
        '200':
          description: the image with poses drawn
          content:
            image/png: {}
        '400':
          description: unreadable image, bad camera, depth of another size, refused URL
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: missing or wrong API key (when keys are configured)
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: unknown pipeline
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: the body did not arrive within http.body_timeout_s
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: body or image too large
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: unsupported media type
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: validation failed
          content: *id001
        '503':
          description: a queue or the decode budget is full, the models are still warming up, or the server
            is stopping (see Retry-After)
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '504':
          description: deadline exceeded
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /v1/models:
    get:
      tags:
      - models
      summary: Pipelines, their models, batching settings and objects
      operationId: list_models_v1_models_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelsResponse'
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v1/models/{name}:
    get:
      tags:
      - models
      summary: One pipeline
      operationId: get_model_v1_models__name__get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PipelineOut'
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: unknown pipeline
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /healthz:
    get:
      tags:
      - ops
      summary: Liveness
      operationId: healthz_healthz_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /readyz:
    get:
      tags:
      - ops
      summary: Readiness
      operationId: readyz_readyz_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '503':
          description: models not loaded/warmed up yet
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /metrics:
    get:
      tags:
      - ops
      summary: Prometheus metrics
      operationId: metrics_metrics_get
      responses:
        '200':
          description: exposition format
          content:
            text/plain: {}
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2:
    get:
      tags:
      - kserve-v2
      summary: Server metadata
      operationId: server_metadata_v2_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ServerMetadata'
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/health/live:
    get:
      tags:
      - kserve-v2
      summary: Liveness (200)
      operationId: live_v2_health_live_get
      responses:
        '200':
          description: live (no body)
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/health/ready:
    get:
      tags:
      - kserve-v2
      summary: 'Readiness: every model loaded and warmed up'
      operationId: ready_v2_health_ready_get
      responses:
        '200':
          description: ready (no body)
        '400':
          description: not ready (no body)
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}:
    get:
      tags:
      - kserve-v2
      summary: 'Model metadata: versions, platform, input and output tensors'
      operationId: model_metadata_latest_v2_models__name__get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelMetadata'
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}/versions/{version}:
    get:
      tags:
      - kserve-v2
      summary: 'Model metadata: versions, platform, input and output tensors'
      operationId: model_metadata_v2_models__name__versions__version__get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      - name: version
        in: path
        required: true
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Version
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelMetadata'
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}/ready:
    get:
      tags:
      - kserve-v2
      summary: Model readiness
      operationId: model_ready_latest_v2_models__name__ready_get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      responses:
        '200':
          description: ready (no body)
        '400':
          description: not ready (no body)
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}/versions/{version}/ready:
    get:
      tags:
      - kserve-v2
      summary: Model readiness
      operationId: model_ready_v2_models__name__versions__version__ready_get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      - name: version
        in: path
        required: true
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Version
      responses:
        '200':
          description: ready (no body)
        '400':
          description: not ready (no body)
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}/config:
    get:
      tags:
      - kserve-v2
      summary: 'Model configuration (Triton''s extension): batching and tensors'
      operationId: model_config_latest_v2_models__name__config_get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelConfig'
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}/versions/{version}/config:
    get:
      tags:
      - kserve-v2
      summary: 'Model configuration (Triton''s extension): batching and tensors'
      operationId: model_config_v2_models__name__versions__version__config_get
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      - name: version
        in: path
        required: true
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Version
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelConfig'
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
  /v2/models/{name}/infer:
    post:
      tags:
      - kserve-v2
      summary: Run the model on input tensors (batched with the pose pipelines' calls)
      operationId: infer_latest_v2_models__name__infer_post
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      responses:
        '200':
          description: 'the outputs: JSON, or with binary outputs the JSON header then their bytes'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/InferResponse'
            application/octet-stream: {}
        '400':
          description: a tensor that does not fit the model, a body that is not an inference request
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '500':
          description: the model failed
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '503':
          description: a queue is full or the models are still warming up (see Retry-After)
          headers:
            Retry-After:
              description: seconds
              schema:
                type: string
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '504':
          description: deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
      requestBody:
        required: true
        description: An inference request. With the binary tensor extension, the body is the JSON header
          (its length in the Inference-Header-Content-Length header) followed by the raw tensors.
        content:
          application/json:
            schema:
              additionalProperties: false
              properties:
                id:
                  anyOf:
                  - type: string
                  - type: 'null'
                  title: Id
                parameters:
                  anyOf:
                  - additionalProperties:
                      anyOf:
                      - type: string
                      - type: integer
                      - type: number
                      - type: boolean
                    type: object
                  - type: 'null'
                  description: 'binary_data_output: the default of every output''s binary_data; timeout:
                    the request''s deadline in microseconds'
                  title: Parameters
                inputs:
                  items:
                    additionalProperties: false
                    properties:
                      name:
                        title: Name
                        type: string
                      shape:
                        description: 'axis 0: the batch, up to the model''s max_batch_size'
                        items:
                          type: integer
                        title: Shape
                        type: array
                      datatype:
                        title: Datatype
                        type: string
                      parameters:
                        anyOf:
                        - additionalProperties:
                            anyOf:
                            - type: string
                            - type: integer
                            - type: number
                            - type: boolean
                          type: object
                        - type: 'null'
                        description: 'binary_data_size: the tensor''s bytes follow the JSON header instead
                          of data'
                        title: Parameters
                      data:
                        anyOf:
                        - items: {}
                          type: array
                        - type: 'null'
                        description: row-major, flat or nested
                        title: Data
                    required:
                    - name
                    - shape
                    - datatype
                    title: RequestInput
                    type: object
                  minItems: 1
                  title: Inputs
                  type: array
                outputs:
                  anyOf:
                  - items:
                      additionalProperties: false
                      properties:
                        name:
                          title: Name
                          type: string
                        parameters:
                          anyOf:
                          - additionalProperties:
                              anyOf:
                              - type: string
                              - type: integer
                              - type: number
                              - type: boolean
                            type: object
                          - type: 'null'
                          description: 'binary_data: true returns the tensor as raw bytes'
                          title: Parameters
                      required:
                      - name
                      title: RequestOutput
                      type: object
                    type: array
                  - type: 'null'
                  description: 'the outputs to return (default: all)'
                  title: Outputs
              required:
              - inputs
              title: InferRequest
              type: object
  /v2/models/{name}/versions/{version}/infer:
    post:
      tags:
      - kserve-v2
      summary: Run the model on input tensors (batched with the pose pipelines' calls)
      operationId: infer_v2_models__name__versions__version__infer_post
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      - name: version
        in: path
        required: true
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Version
      responses:
        '200':
          description: 'the outputs: JSON, or with binary outputs the JSON header then their bytes'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/InferResponse'
            application/octet-stream: {}
        '400':
          description: a tensor that does not fit the model, a body that is not an inference request
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '404':
          description: no model or version of that name
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '500':
          description: the model failed
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '503':
          description: a queue is full or the models are still warming up (see Retry-After)
          headers:
            Retry-After:
              description: seconds
              schema:
                type: string
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '504':
          description: deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
      requestBody:
        required: true
        description: An inference request. With the binary tensor extension, the body is the JSON header
          (its length in the Inference-Header-Content-Length header) followed by the raw tensors.
        content:
          application/json:
            schema:
              additionalProperties: false
              properties:
                id:
                  anyOf:
                  - type: string
                  - type: 'null'
                  title: Id
                parameters:
                  anyOf:
                  - additionalProperties:
                      anyOf:
                      - type: string
                      - type: integer
                      - type: number
                      - type: boolean
                    type: object
                  - type: 'null'
                  description: 'binary_data_output: the default of every output''s binary_data; timeout:
                    the request''s deadline in microseconds'
                  title: Parameters
                inputs:
                  items:
                    additionalProperties: false
                    properties:
                      name:
                        title: Name
                        type: string
                      shape:
                        description: 'axis 0: the batch, up to the model''s max_batch_size'
                        items:
                          type: integer
                        title: Shape
                        type: array
                      datatype:
                        title: Datatype
                        type: string
                      parameters:
                        anyOf:
                        - additionalProperties:
                            anyOf:
                            - type: string
                            - type: integer
                            - type: number
                            - type: boolean
                          type: object
                        - type: 'null'
                        description: 'binary_data_size: the tensor''s bytes follow the JSON header instead
                          of data'
                        title: Parameters
                      data:
                        anyOf:
                        - items: {}
                          type: array
                        - type: 'null'
                        description: row-major, flat or nested
                        title: Data
                    required:
                    - name
                    - shape
                    - datatype
                    title: RequestInput
                    type: object
                  minItems: 1
                  title: Inputs
                  type: array
                outputs:
                  anyOf:
                  - items:
                      additionalProperties: false
                      properties:
                        name:
                          title: Name
                          type: string
                        parameters:
                          anyOf:
                          - additionalProperties:
                              anyOf:
                              - type: string
                              - type: integer
                              - type: number
                              - type: boolean
                            type: object
                          - type: 'null'
                          description: 'binary_data: true returns the tensor as raw bytes'
                          title: Parameters
                      required:
                      - name
                      title: RequestOutput
                      type: object
                    type: array
                  - type: 'null'
                  description: 'the outputs to return (default: all)'
                  title: Outputs
              required:
              - inputs
              title: InferRequest
              type: object
  /v2/repository/index:
    post:
      tags:
      - kserve-v2
      summary: The store's models and their state (Triton's repository extension)
      operationId: repository_index_v2_repository_index_post
      requestBody:
        content:
          application/json:
            schema:
              anyOf:
              - $ref: '#/components/schemas/RepositoryIndexRequest'
              - type: 'null'
              title: Body
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                items:
                  $ref: '#/components/schemas/RepositoryModel'
                type: array
                title: Response Repository Index V2 Repository Index Post
        '400':
          description: a body that is not an index request
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/V2Error'
        '422':
          description: validation failed
          content: *id001
        '401':
          description: missing or wrong API key (when keys are configured)
          content: *id001
components:
  schemas:
    BatchOut:
      properties:
        detector:
          type: integer
          title: Detector
          description: size of the detector call that served this request
        pose:
          items:
            type: integer
          type: array
          title: Pose
          description: sizes of the pose-model calls that served its crops
      type: object
      required:
      - detector
      - pose
      title: BatchOut
    BatchingOut:
      properties:
        max_batch_size:
          type: integer
          title: Max Batch Size
        max_delay_ms:
          type: number
          title: Max Delay Ms
        queue_size:
          type: integer
          title: Queue Size
      type: object
      required:
      - max_batch_size
      - max_delay_ms
      - queue_size
      title: BatchingOut
    ConfigTensor:
      properties:
        name:
          type: string
          title: Name
        data_type:
          type: string
          title: Data Type
          description: TYPE_FP32, ...
        dims:
          items:
            type: integer
          type: array
          title: Dims
          description: without the batch axis
      type: object
      required:
      - name
      - data_type
      - dims
      title: ConfigTensor
    DynamicBatching:
      properties:
        max_queue_delay_microseconds:
          type: integer
          title: Max Queue Delay Microseconds
        max_queue_size:
          type: integer
          title: Max Queue Size
      type: object
      required:
      - max_queue_delay_microseconds
      - max_queue_size
      title: DynamicBatching
    Health:
      properties:
        status:
          type: string
          title: Status
      type: object
      required:
      - status
      title: Health
    ImageInfo:
      properties:
        width:
          type: integer
          title: Width
        height:
          type: integer
          title: Height
      type: object
      required:
      - width
      - height
      title: ImageInfo
    InferResponse:
      properties:
        model_name:
          type: string
          title: Model Name
        model_version:
          type: string
          title: Model Version
        id:
          anyOf:
          - type: string
          - type: 'null'
          title: Id
        outputs:
          items:
            $ref: '#/components/schemas/ResponseOutput'
          type: array
          title: Outputs
      type: object
      required:
      - model_name
      - model_version
      - outputs
      title: InferResponse
    ModelConfig:
      properties:
        name:
          type: string
          title: Name
        platform:
          type: string
          title: Platform
        backend:
          type: string
          title: Backend
        max_batch_size:
          type: integer
          title: Max Batch Size
        input:
          items:
            $ref: '#/components/schemas/ConfigTensor'
          type: array
          title: Input
        output:
          items:
            $ref: '#/components/schemas/ConfigTensor'
          type: array
          title: Output
        dynamic_batching:
          $ref: '#/components/schemas/DynamicBatching'
      type: object
      required:
      - name
      - platform
      - backend
      - max_batch_size
      - input
      - output
      - dynamic_batching
      title: ModelConfig
      description: The subset of Triton's model configuration that describes a store model.
    ModelMetadata:
      properties:
        name:
          type: string
          title: Name
        versions:
          items:
            type: string
          type: array
          title: Versions
        platform:
          type: string
          title: Platform
        inputs:
          items:
            $ref: '#/components/schemas/TensorMetadata'
          type: array
          title: Inputs
        outputs:
          items:
            $ref: '#/components/schemas/TensorMetadata'
          type: array
          title: Outputs
      type: object
      required:
      - name
      - versions
      - platform
      - inputs
      - outputs
      title: ModelMetadata
    ModelOut:
      properties:
        name:
          type: string
          title: Name
        role:
          type: string
          title: Role
        kind:
          type: string
          title: Kind
        version:
          type: integer
          title: Version
        input_size:
          items:
            type: integer
          type: array
          title: Input Size
        inputs:
          items:
            $ref: '#/components/schemas/TensorOut'
          type: array
          title: Inputs
        outputs:
          items:
            $ref: '#/components/schemas/TensorOut'
          type: array
          title: Outputs
        batching:
          $ref: '#/components/schemas/BatchingOut'
        execution_provider:
          anyOf:
          - type: string
          - type: 'null'
          title: Execution Provider
          description: the onnxruntime execution provider the model runs on (CPUExecutionProvider, CUDAExecutionProvider
            or TensorrtExecutionProvider; setting onnx.execution_provider); null for a session that is
            not onnxruntime's
      type: object
      required:
      - name
      - role
      - kind
      - version
      - input_size
      - inputs
      - outputs
      - batching
      title: ModelOut
    ModelsResponse:
      properties:
        default_pipeline:
          type: string
          title: Default Pipeline
        pipelines:
          items:
            $ref: '#/components/schemas/PipelineOut'
          type: array
          title: Pipelines
      type: object
      required:
      - default_pipeline
      - pipelines
      title: ModelsResponse
    ObjectOut:
      properties:
        id:
          type: integer
          title: Id
        name:
          type: string
          title: Name
        diameter_mm:
          type: number
          title: Diameter Mm
        symmetric:
          type: boolean
          title: Symmetric
        max_instances:
          anyOf:
          - type: integer
          - type: 'null'
          title: Max Instances
          description: 'poses kept per image for this object (null: no limit)'
        scale_axis:
          anyOf:
          - type: string
          - type: 'null'
          title: Scale Axis
          description: 'category-level objects: the box side (x, y or z) whose length sets the scale (request
            size_m); null for an object known exactly'
        default_size_m:
          anyOf:
          - type: number
          - type: 'null'
          title: Default Size M
          description: 'category-level objects: the size along scale_axis assumed without size_m or depth,
            metres'
      type: object
      required:
      - id
      - name
      - diameter_mm
      - symmetric
      title: ObjectOut
    PipelineOut:
      properties:
        name:
          type: string
          title: Name
        version:
          type: string
          title: Version
        default:
          type: boolean
          title: Default
        description:
          type: string
          title: Description
        kind:
          type: string
          title: Kind
        needs_depth:
          type: boolean
          title: Needs Depth
        refine:
          type: string
          enum:
          - none
          - icp
          title: Refine
          description: the refinement a request that sets no `refine` gets when it has depth
          default: none
        detector:
          $ref: '#/components/schemas/ModelOut'
        pose_model:
          $ref: '#/components/schemas/ModelOut'
        object_set:
          type: string
          title: Object Set
        objects:
          items:
            $ref: '#/components/schemas/ObjectOut'
          type: array
          title: Objects
        source:
          type: string
          title: Source
          description: where the models come from
          default: ''
        licence:
          type: string
          title: Licence
          description: the models' licence
          default: ''
      type: object
      required:
      - name
      - version
      - default
      - description
      - kind
      - needs_depth
      - detector
      - pose_model
      - object_set
      - objects
      title: PipelineOut
    PipelineRef:
      properties:
        name:
          type: string
          title: Name
        version:
          type: string
          title: Version
        detector:
          type: string
          title: Detector
        pose_model:
          type: string
          title: Pose Model
        kind:
          type: string
          title: Kind
      type: object
      required:
      - name
      - version
      - detector
      - pose_model
      - kind
      title: PipelineRef
    PoseOut:
      properties:
        object_id:
          type: integer
          title: Object Id
        object_name:
          type: string
          title: Object Name
        confidence:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Confidence
        detection_score:
          type: number
          title: Detection Score
          description: the detector's score; 1 for a box of the request
        bbox_xyxy:
          items:
            type: number
          type: array
          maxItems: 4
          minItems: 4
          title: Bbox Xyxy
          description: pixels
        rotation:
          items:
            items:
              type: number
            type: array
          type: array
          title: Rotation
          description: 3x3 row-major, camera-from-object
        translation_m:
          items:
            type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Translation M
          description: camera frame, m
        quaternion_xyzw:
          items:
            type: number
          type: array
          maxItems: 4
          minItems: 4
          title: Quaternion Xyzw
        cuboid_px:
          items:
            items:
              type: number
            type: array
          type: array
          title: Cuboid Px
          description: 8 projected box corners then the centre, px
        size_m:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Size M
          description: 'category-level kinds: box size, m'
        solver:
          $ref: '#/components/schemas/SolverOut'
      type: object
      required:
      - object_id
      - object_name
      - confidence
      - detection_score
      - bbox_xyxy
      - rotation
      - translation_m
      - quaternion_xyzw
      - cuboid_px
      - solver
      title: PoseOut
    PoseResponse:
      properties:
        request_id:
          type: string
          title: Request Id
        pipeline:
          $ref: '#/components/schemas/PipelineRef'
        image:
          $ref: '#/components/schemas/ImageInfo'
        poses:
          items:
            $ref: '#/components/schemas/PoseOut'
          type: array
          title: Poses
        timings_ms:
          $ref: '#/components/schemas/Timings'
        batch:
          $ref: '#/components/schemas/BatchOut'
      type: object
      required:
      - request_id
      - pipeline
      - image
      - poses
      - timings_ms
      - batch
      title: PoseResponse
    RepositoryIndexRequest:
      properties:
        ready:
          type: boolean
          title: Ready
          description: list only the models that are ready
          default: false
      additionalProperties: false
      type: object
      title: RepositoryIndexRequest
    RepositoryModel:
      properties:
        name:
          type: string
          title: Name
        version:
          type: string
          title: Version
        state:
          type: string
          title: State
          description: READY or UNAVAILABLE
        reason:
          type: string
          title: Reason
          default: ''
      type: object
      required:
      - name
      - version
      - state
      title: RepositoryModel
    ResponseOutput:
      properties:
        name:
          type: string
          title: Name
        shape:
          items:
            type: integer
          type: array
          title: Shape
        datatype:
          type: string
          title: Datatype
        parameters:
          anyOf:
          - additionalProperties:
              anyOf:
              - type: string
              - type: integer
              - type: number
              - type: boolean
            type: object
          - type: 'null'
          title: Parameters
        data:
          anyOf:
          - items: {}
            type: array
          - type: 'null'
          title: Data
      type: object
      required:
      - name
      - shape
      - datatype
      title: ResponseOutput
    ServerMetadata:
      properties:
        name:
          type: string
          title: Name
        version:
          type: string
          title: Version
        extensions:
          items:
            type: string
          type: array
          title: Extensions
      type: object
      required:
      - name
      - version
      - extensions
      title: ServerMetadata
    SolverOut:
      properties:
        method:
          type: string
          title: Method
        inliers:
          type: integer
          title: Inliers
        reprojection_error_px:
          anyOf:
          - type: number
          - type: 'null'
          title: Reprojection Error Px
        fit_rmse_mm:
          anyOf:
          - type: number
          - type: 'null'
          title: Fit Rmse Mm
        refined:
          type: boolean
          title: Refined
      type: object
      required:
      - method
      - inliers
      - refined
      title: SolverOut
    TensorMetadata:
      properties:
        name:
          type: string
          title: Name
        datatype:
          type: string
          title: Datatype
          description: FP32, FP16, INT64, INT32 or UINT8
        shape:
          items:
            type: integer
          type: array
          title: Shape
          description: '-1: any size (axis 0 is the batch axis)'
      type: object
      required:
      - name
      - datatype
      - shape
      title: TensorMetadata
    TensorOut:
      properties:
        name:
          type: string
          title: Name
        shape:
          items:
            type: integer
          type: array
          title: Shape
        dtype:
          type: string
          title: Dtype
      type: object
      required:
      - name
      - shape
      - dtype
      title: TensorOut
    Timings:
      properties:
        fetch:
          type: number
          title: Fetch
          default: 0.0
        decode:
          type: number
          title: Decode
          description: images to arrays, camera checks
          default: 0.0
        preprocess:
          type: number
          title: Preprocess
          description: detector letterbox, pose-model crops
          default: 0.0
        queue_wait:
          type: number
          title: Queue Wait
          default: 0.0
        detect:
          type: number
          title: Detect
          default: 0.0
        pose:
          type: number
          title: Pose
          default: 0.0
        solve:
          type: number
          title: Solve
          default: 0.0
        refine:
          type: number
          title: Refine
          default: 0.0
        total:
          type: number
          title: Total
          default: 0.0
      type: object
      title: Timings
      description: Server-side time per stage of one request, milliseconds.
    V2Error:
      properties:
        error:
          type: string
          title: Error
      type: object
      required:
      - error
      title: V2Error
      description: 'The protocol''s error body (every non-200 answer of a ``/v2`` route but the health

        checks, which answer with the status only).'
    BoxIn:
      additionalProperties: false
      description: 'A detection given by the caller: the pose stage runs on it instead of the detector''s.'
      properties:
        bbox_xyxy:
          description: x0, y0, x1, y1 in image pixels, inside the image
          items:
            type: number
          maxItems: 4
          minItems: 4
          title: Bbox Xyxy
          type: array
        object:
          anyOf:
          - type: integer
          - type: string
          description: object id or name of the pipeline's object set
          title: Object
      required:
      - bbox_xyxy
      - object
      title: BoxIn
      type: object
    CameraIn:
      additionalProperties: false
      properties:
        fx:
          description: focal length x, pixels
          title: Fx
          type: number
        fy:
          description: focal length y, pixels
          title: Fy
          type: number
        cx:
          description: principal point x, pixels
          title: Cx
          type: number
        cy:
          description: principal point y, pixels
          title: Cy
          type: number
        depth_scale:
          anyOf:
          - type: number
          - type: 'null'
          default: null
          description: millimetres per unit of a 16-bit depth PNG (BOP); default 1
          title: Depth Scale
        width:
          anyOf:
          - type: integer
          - type: 'null'
          default: null
          title: Width
        height:
          anyOf:
          - type: integer
          - type: 'null'
          default: null
          title: Height
      required:
      - fx
      - fy
      - cx
      - cy
      title: CameraIn
      type: object
    PoseRequestJSON:
      additionalProperties: false
      description: '``application/json`` form: images by URL or base64, exactly one source each.'
      properties:
        pipeline:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          description: pipeline name; default pipeline if unset
          title: Pipeline
        objects:
          anyOf:
          - items:
              anyOf:
              - type: integer
              - type: string
            type: array
          - type: 'null'
          default: null
          description: object ids or names to keep (all if unset)
          title: Objects
        min_confidence:
          default: 0.0
          maximum: 1.0
          minimum: 0.0
          title: Min Confidence
          type: number
        max_detections:
          anyOf:
          - minimum: 1
            type: integer
          - type: 'null'
          default: null
          title: Max Detections
        refine:
          anyOf:
          - enum:
            - none
            - icp
            type: string
          - type: 'null'
          default: null
          description: 'icp: refine each pose on the depth points of its box; none: do not; unset: the
            pipeline''s default (its `refine`, applied when the request has depth)'
          title: Refine
        timeout_ms:
          anyOf:
          - minimum: 1
            type: integer
          - type: 'null'
          default: null
          description: deadline for this request
          title: Timeout Ms
        boxes:
          anyOf:
          - items:
              $ref: '#/components/schemas/BoxIn'
            type: array
          - type: 'null'
          default: null
          description: detections to estimate poses for, instead of the detector's (at most max_detections);
            their poses have detection_score 1
          title: Boxes
        size_m:
          anyOf:
          - exclusiveMinimum: 0
            maximum: 100
            type: number
          - type: 'null'
          default: null
          description: 'category-level objects: the object''s size along its scale axis (the height for
            the bundled categories), metres; the translation assumes it'
          title: Size M
        rgb_url:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Rgb Url
        rgb_base64:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Rgb Base64
        depth_url:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Depth Url
        depth_base64:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Depth Base64
        camera:
          $ref: '#/components/schemas/CameraIn'
      required:
      - camera
      title: PoseRequestJSON
      type: object
    Problem:
      description: RFC 9457 problem details.
      properties:
        type:
          title: Type
          type: string
        title:
          title: Title
          type: string
        status:
          title: Status
          type: integer
        detail:
          title: Detail
          type: string
        instance:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Instance
        request_id:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Request Id
        field:
          anyOf:
          - type: string
          - type: 'null'
          default: null
          title: Field
      required:
      - type
      - title
      - status
      - detail
      title: Problem
      type: object
