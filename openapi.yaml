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
                timeout_ms:
                  type: integer
                  minimum: 1.0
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
          description: a queue is full or the models are still warming up (see Retry-After)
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
                timeout_ms:
                  type: integer
                  minimum: 1.0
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
          description: a queue is full or the models are still warming up (see Retry-After)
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
          default: none
          enum:
          - none
          - icp
          title: Refine
          type: string
        timeout_ms:
          anyOf:
          - minimum: 1
            type: integer
          - type: 'null'
          default: null
          description: deadline for this request
          title: Timeout Ms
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
