#version 450
// afford-studio observation camera, vertex stage: the clip position only. SAPIEN matches a shader's
// descriptor sets and vertex attributes by name, so every binding and attribute of its gbuffer
// interface is declared even though only `position` and the matrices are used.

layout(set = 0, binding = 0) uniform CameraBuffer {
  mat4 viewMatrix;
  mat4 projectionMatrix;
  mat4 viewMatrixInverse;
  mat4 projectionMatrixInverse;
  float width;
  float height;
} cameraBuffer;

layout(set = 1, binding = 0) uniform ObjectTransformBuffer {
  mat4 modelMatrix;
} objectTransformBuffer;

layout(set = 1, binding = 1) uniform ObjectDataBuffer {
  uvec4 segmentation;
  float transparency;
  int shadeFlat;
} objectDataBuffer;

layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec2 uv;
layout(location = 3) in vec3 tangent;
layout(location = 4) in vec3 bitangent;

void main() {
  gl_Position = cameraBuffer.projectionMatrix * (cameraBuffer.viewMatrix *
                (objectTransformBuffer.modelMatrix * vec4(position, 1.0)));
}
